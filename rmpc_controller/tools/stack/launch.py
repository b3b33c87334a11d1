"""The stack as separate OS processes, as on the robot: a CAN bus server and one process a node.

* :class:`CanServer`: python-can-remote's server (its ``RemoteServer``, as
  ``python -m can_remote`` runs it, in :mod:`rmpc_controller.tools.can_server`, which can
  also lose frames on request) serving a python-can ``virtual`` bus on 127.0.0.1 over a
  websocket; the bridge and the simulated
  drives open it with ``can_interface: remote``, ``can_channel: ws://127.0.0.1:PORT/``, so
  their CAN frames cross process boundaries as they would cross the cable.
* :class:`NodeProcess`: one node started from its console script (``rmpc_node``,
  ``rmpc_can_bridge``, ...) with ``--ros-args --params-file`` files, its own DDS domain on
  loopback, stdout/stderr in a log file; stopped with a real signal.

Used by ``rmpc_demo --processes``, ``rmpc_faults`` and the process tests.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import signal as _signal
import socket
import subprocess
import sys
import time
from typing import Any, Mapping, Sequence

import yaml


def interrupt_on_sigterm() -> None:
    """Make SIGTERM raise KeyboardInterrupt, so the ``finally`` blocks stop the processes."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    _signal.signal(_signal.SIGTERM, handler)


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


#: Environment variable naming the ROS domain IDs that :func:`random_domain_id` picks from,
#: ``LO-HI`` (both included; default 1-100): two runs on one machine that must never meet
#: (two test workers, a test run beside a demo) get ranges that do not overlap.
DOMAIN_IDS_ENV = 'RMPC_DOMAIN_IDS'


def domain_id_range() -> tuple[int, int]:
    """(lo, hi) of :data:`DOMAIN_IDS_ENV`, or (1, 100); ValueError when it is malformed."""
    text = os.environ.get(DOMAIN_IDS_ENV, '').strip()
    if not text:
        return 1, 100
    try:
        lo, hi = (int(part) for part in text.split('-'))
    except ValueError:
        raise ValueError(f'{DOMAIN_IDS_ENV} (={text!r}) must be LO-HI, two integers') from None
    if not 0 <= lo <= hi <= 232:
        raise ValueError(f'{DOMAIN_IDS_ENV} (={text!r}) must satisfy 0 <= LO <= HI <= 232 '
                         "(Fast DDS's domain IDs)")
    return lo, hi


def random_domain_id() -> int:
    """Return a ROS domain ID drawn at random from :func:`domain_id_range`."""
    lo, hi = domain_id_range()
    return int.from_bytes(os.urandom(4), 'little') % (hi - lo + 1) + lo


def executable(name: str) -> list[str]:
    """Command line of a console script: beside this interpreter, on PATH, or colcon's."""
    here = Path(sys.executable).parent / name
    if here.is_file():
        return [str(here)]
    found = shutil.which(name)
    if found:
        return [found]
    try:   # a colcon install: lib/<package>/<name>, where ros2 run looks
        from ament_index_python.packages import get_package_prefix
        lib = Path(get_package_prefix('rmpc_controller')) / 'lib' / 'rmpc_controller' / name
        if lib.is_file():
            return [str(lib)]
    except Exception:  # noqa: BLE001 - the ament index is optional here
        pass
    raise FileNotFoundError(f'console script {name!r} not found beside {sys.executable}, on '
                            'PATH nor in the ament index (is the package installed?)')


def ros_env(domain_id: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of a node process: the run's DDS domain, discovery on loopback only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    if extra:
        env.update(extra)
    return env


def write_params(path: Path, node: str, values: Mapping[str, Any]) -> Path:
    """Write a ROS 2 parameter file ``{/**/node: {ros__parameters: values}}``.

    The section applies to the node under any namespace (as the robot files' do).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({f'/**/{node}': {'ros__parameters': dict(values)}},
                                   sort_keys=True))
    return path


class CanServer:
    """python-can-remote's server on 127.0.0.1 serving one ``virtual`` channel."""

    def __init__(self, log: Path, channel: str = 'rmpc', port: int | None = None,
                 timeout: float = 10.0, seed: int = 0) -> None:
        self.port = port or free_port()
        self.channel = channel
        self.url = f'ws://127.0.0.1:{self.port}/'
        log.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log, 'wb')
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'rmpc_controller.tools.can_server', '--channel', channel,
             '--host', '127.0.0.1', '--port', str(self.port), '--seed', str(seed)],
            stdin=subprocess.PIPE, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True)
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f'CAN server exited with {self.proc.returncode}; see {log}')
            try:
                with socket.create_connection(('127.0.0.1', self.port), timeout=0.2):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    self.close()
                    raise TimeoutError(f'CAN server not listening on {self.port}') from None
                time.sleep(0.05)

    def set_drop(self, fraction: float) -> None:
        """Lose this fraction of the frames from now on (0: none)."""
        self.proc.stdin.write(f'drop {fraction}\n'.encode())
        self.proc.stdin.flush()

    def bus_params(self) -> dict[str, Any]:
        """Return the bridge's / drive simulator's bus parameters for this server."""
        return {'can_interface': 'remote', 'can_channel': self.url}

    def bus(self):
        """Open a python-can client bus on this server (for injecting or sniffing frames)."""
        from rmpc_controller.drive.bus import open_bus
        return open_bus('remote', self.url, 0)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            self.proc.send_signal(_signal.SIGINT)
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(3.0)
        self._log.close()


class NodeProcess:
    """One node as an OS process started from its console script.

    Parameters
    ----------
    script : str
        Console script (``rmpc_node``, ``rmpc_can_bridge``, ``rmpc_drive_sim``, ...).
    params_files : sequence of paths
        ``--params-file`` arguments, in order (later ones override earlier ones).
    log : path
        File for the process's stdout and stderr.
    domain_id : int
        ROS_DOMAIN_ID of the run.
    overrides : mapping, optional
        ``-p name:=value`` arguments (after the files).
    env : mapping, optional
        Extra environment variables.
    remaps : mapping, optional
        ``-r from:=to`` topic remappings.
    """

    def __init__(self, script: str, params_files: Sequence[Path], log: Path, domain_id: int,
                 overrides: Mapping[str, Any] | None = None,
                 env: Mapping[str, str] | None = None,
                 remaps: Mapping[str, str] | None = None) -> None:
        self.script = script
        self.log_path = log
        cmd = executable(script) + ['--ros-args']
        for f in params_files:
            cmd += ['--params-file', str(f)]
        for k, v in (overrides or {}).items():
            cmd += ['-p', f'{k}:={_ros_value(v)}']
        for a, b in (remaps or {}).items():
            cmd += ['-r', f'{a}:={b}']
        log.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log, 'wb')
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=ros_env(domain_id, env), start_new_session=True)
        self.started = time.monotonic()
        self.signalled_at: float | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> float:
        """Send ``sig``; return the time it was sent (``time.monotonic``)."""
        t = time.monotonic()
        if self.alive():
            self.proc.send_signal(sig)
        self.signalled_at = self.signalled_at or t
        return t

    def stop(self, sig: int = _signal.SIGINT, timeout: float = 10.0) -> int:
        """Stop with ``sig`` (SIGKILL after ``timeout``); return the exit code."""
        if self.alive():
            self.signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if not self._log.closed:
            self._log.close()
        return int(self.proc.returncode)

    def output(self) -> str:
        """Return what the process has written so far (stdout and stderr)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')


def _ros_value(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_ros_value(x) for x in v) + ']'
    return str(v)


__all__ = ['DOMAIN_IDS_ENV', 'CanServer', 'NodeProcess', 'domain_id_range', 'executable',
           'free_port', 'interrupt_on_sigterm', 'random_domain_id', 'ros_env', 'write_params']
