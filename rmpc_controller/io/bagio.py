"""rosbag2 (mcap) writing that survives being stopped at any time, and bag reading helpers.

:class:`CrashSafeBagWriter` writes a rosbag2 directory (``metadata.yaml`` + one ``.mcap``)
with rosbags' MCAP record helpers. Unlike ``rosbags.rosbag2.Writer``, which keeps messages
in a 1 MiB chunk in memory and writes the summary, the footer and ``metadata.yaml`` only in
``close()``, this writer makes the bag readable after every :meth:`flush`:

- messages are written as top-level MCAP Message records (chunks are optional in MCAP);
- each flush appends the buffered records *and* a Footer with ``summary_start = 0`` plus
  the closing magic in one ``os.pwrite`` at the offset of the previous footer, so the file
  on disk always ends with a valid footer (a reader then scans the data section; rosbags'
  ``McapReader`` does exactly that when the footer has no summary offset); a process killed
  between two flushes loses at most the messages of one flush period;
- ``metadata.yaml`` is rewritten atomically (temporary file + rename) on each flush that
  added messages or topics.

:func:`repair_mcap` recovers a file cut off at an arbitrary byte (e.g. a copy truncated
mid-write, or a bag of another writer that died): it keeps the complete records and writes a
new footer. :func:`open_any` opens any rosbag2 directory (mcap or sqlite3, by rosbags'
``AnyReader``), repairing a cut-off mcap into a copy first if it cannot be read.
"""

from __future__ import annotations

from io import BytesIO
import os
from pathlib import Path
import shutil
import struct
import tempfile
from typing import Any, Sequence

from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import (
    Channel,
    Schema,
    write_channel,
    write_record,
    write_schema,
    write_string,
    write_uint32,
    write_uint64,
)
from rosbags.typesys import Stores, get_typestore

MAGIC = b'\x89MCAP0\r\n'
FOOTER_SIZE = 1 + 8 + 20  # op, record length, summary_start, summary_offset_start, crc
OP_HEADER, OP_FOOTER, OP_MESSAGE, OP_DATA_END = 0x01, 0x02, 0x05, 0x0F

_TYPESTORE = None


def typestore():
    """Return the ROS 2 Jazzy type store of rosbags (built once)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _footer() -> bytes:
    rec = BytesIO()
    write_uint64(rec, 0)  # summary_start: no summary, readers scan the data section
    write_uint64(rec, 0)  # summary_offset_start
    write_uint32(rec, 0)  # summary crc (not computed)
    out = BytesIO()
    write_record(out, OP_FOOTER, rec)
    return out.getvalue() + MAGIC


class CrashSafeBagWriter:
    """rosbag2 directory with one mcap file, readable after every :meth:`flush`.

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists already, not overwriting')
        self.path.mkdir(parents=True)
        self.mcap_path = self.path / f'{self.path.name}.mcap'
        self.fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        head = BytesIO()
        head.write(MAGIC)
        rec = BytesIO()
        write_string(rec, 'ros2')
        write_string(rec, 'rmpc_record')
        write_record(head, OP_HEADER, rec)
        self.data_end = len(head.getvalue())  # where the footer starts
        os.pwrite(self.fd, head.getvalue() + _footer(), 0)
        self.pending = BytesIO()
        self.schemas: dict[str, Schema] = {}
        self.channels: list[Channel] = []
        self.topics: list[dict[str, Any]] = []
        self.counts: list[int] = []
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        self.messages = 0
        self._dirty = True
        self.closed = False
        self._write_metadata()

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> int:
        """Register a topic (``msgtype`` like ``nav_msgs/msg/Odometry``); return its id."""
        ts = typestore()
        if msgtype not in self.schemas:
            msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
            schema = Schema(len(self.schemas) + 1, msgtype, 'ros2msg', msgdef)
            self.schemas[msgtype] = schema
            write_schema(self.pending, schema)
        qos_text = _qos_text(list(qos))
        meta = BytesIO()
        write_string(meta, 'offered_qos_profiles')
        write_string(meta, qos_text)
        channel = Channel(len(self.channels) + 1, msgtype, topic, 'cdr', meta.getvalue())
        self.channels.append(channel)
        write_channel(self.pending, channel, list(self.schemas.values()))
        self.topics.append({'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
                            'offered_qos_profiles': dump_qos_v9(list(qos)),
                            'type_description_hash': ts.hash_rihs01(msgtype)})
        self.counts.append(0)
        self._dirty = True
        return channel.id

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Buffer one serialized (CDR) message of ``topic_id`` received at ``timestamp_ns``."""
        head = struct.pack('<BQHIQQ', OP_MESSAGE, 2 + 4 + 8 + 8 + len(data), topic_id, 0,
                           timestamp_ns, timestamp_ns)
        self.pending.write(head)
        self.pending.write(data)
        self.counts[topic_id - 1] += 1
        self.messages += 1
        self.start_ns = min(self.start_ns, timestamp_ns)
        self.end_ns = max(self.end_ns, timestamp_ns)
        self._dirty = True

    def flush(self) -> None:
        """Append the buffered records and a new footer in one write; update metadata.yaml."""
        if self.closed:
            return
        body = self.pending.getvalue()
        if body:
            os.pwrite(self.fd, body + _footer(), self.data_end)
            self.data_end += len(body)
            self.pending = BytesIO()
        if self._dirty:
            self._write_metadata()
            self._dirty = False

    def close(self) -> None:
        """Flush and close (the file keeps its footer without summary; readers scan it)."""
        if self.closed:
            return
        self.flush()
        os.fsync(self.fd)
        os.close(self.fd)
        self.closed = True

    def _write_metadata(self) -> None:
        duration = max(0, self.end_ns - self.start_ns) if self.messages else 0
        start = self.start_ns if self.messages else 0
        info = {
            'version': 9,
            'storage_identifier': 'mcap',
            'relative_file_paths': [self.mcap_path.name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.messages,
            'topics_with_message_count': [
                {'topic_metadata': t, 'message_count': n}
                for t, n in zip(self.topics, self.counts)],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': self.mcap_path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.messages}],
            'custom_data': None,
            'ros_distro': 'rosbags',
        }
        write_metadata(self.path, info)

    def __enter__(self) -> 'CrashSafeBagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _qos_text(qos: list[Qos]) -> str:
    from ruamel.yaml import YAML
    dumped = dump_qos_v9(qos)
    stream = BytesIO()
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    yaml.dump(dumped, stream)
    return stream.getvalue().decode().strip()


def write_metadata(path: Path, info: dict[str, Any]) -> None:
    """Write ``path/metadata.yaml`` atomically (temporary file, then rename)."""
    from ruamel.yaml import YAML
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    fd, tmp = tempfile.mkstemp(prefix='.metadata.', suffix='.yaml', dir=path)
    with os.fdopen(fd, 'w') as f:
        yaml.dump({'rosbag2_bagfile_information': info}, f)
    os.chmod(tmp, 0o644)  # mkstemp makes it private
    os.replace(tmp, path / 'metadata.yaml')


def repair_mcap(src: str | Path, dst: str | Path) -> int:
    """Copy the complete records of a cut-off mcap ``src`` to ``dst`` and close it validly.

    Returns
    -------
    int
        Number of top-level records kept (a truncated chunk is dropped whole).
    """
    data = Path(src).read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f'{src}: not an mcap file')
    pos, kept = len(MAGIC), 0
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + 9 + length
        if op == OP_FOOTER or op == OP_DATA_END or end > len(data) or op == 0:
            break
        pos, kept = end, kept + 1
    Path(dst).write_bytes(data[:pos] + _footer())
    return kept


def open_any(path: str | Path, workdir: str | Path | None = None):
    """Return an opened ``rosbags.highlevel.AnyReader`` for a rosbag2 directory.

    mcap or sqlite3. An mcap bag that cannot be read as it is (cut off without a footer) is
    repaired into a copy under ``workdir`` (default: a temporary directory) and that is
    opened; ``reader.repaired`` tells which. Close the reader when done.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import ReaderError
    path = Path(path)
    ts = typestore()
    reader = AnyReader([path], default_typestore=ts)
    try:
        reader.open()
        reader.repaired = False
        return reader
    except (ReaderError, Exception) as first:  # noqa: BLE001 - try a repair below
        mcaps = sorted(path.glob('*.mcap')) if path.is_dir() else []
        if not mcaps:
            raise
        work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix='rmpc_bag_'))
        fixed = work / path.name
        if fixed.exists():
            shutil.rmtree(fixed)
        fixed.mkdir(parents=True)
        for f in path.iterdir():
            if f.suffix != '.mcap' and f.is_file():
                shutil.copy2(f, fixed / f.name)
        for m in mcaps:
            repair_mcap(m, fixed / m.name)
        reader = AnyReader([fixed], default_typestore=ts)
        try:
            reader.open()
        except Exception:
            raise first from None
        reader.repaired = True
        return reader
