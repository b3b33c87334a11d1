"""Probes of a running stack, for the fault matrix and the process tests.

- :class:`Sniffer`: every RPDO (the wheel commands the drives get), EMCY and periodic frame
  (SYNC, heartbeats) on the CAN bus server, timestamped by the server;
- :class:`StallMonitor`: stalls of the whole machine (a virtual machine's host taking its
  CPUs) and the CPUs' steal time during a run;
- :class:`EStopBeat`: an operator's e-stop box, ``e_stop`` false at 10 Hz from a node of its own.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import subprocess
import sys
import threading
from typing import Any

__all__ = ['EStopBeat', 'STALL_MIN', 'Sniffer', 'StallMonitor']


class Sniffer:
    """Records RPDO1 targets and EMCY frames of both drives from the bus server."""

    def __init__(self, server, node_ids: tuple[int, int], master_id: int) -> None:
        self.bus = server.bus()
        self.ids = node_ids
        self.rpdo: dict[int, list[tuple[float, int]]] = {n: [] for n in node_ids}
        self.emcy: list[tuple[float, int, int]] = []   # (time, node, code)
        #: times of the periodic frames whose gaps show a stalled sender: SYNC, heartbeats
        self.periodic: dict[str, list[float]] = {'sync': [], 'master_heartbeat': [],
                                                 **{f'heartbeat_{n}': [] for n in node_ids}}
        self._hb = {0x700 + master_id: 'master_heartbeat',
                    **{0x700 + n: f'heartbeat_{n}' for n in node_ids}}
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True, name='sniffer')
        self._th.start()

    def _run(self) -> None:
        import struct
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.2)
            except Exception:  # noqa: BLE001 - the server went away
                return
            if msg is None or msg.is_error_frame:
                continue
            cob = msg.arbitration_id
            if cob == 0x80 and not msg.data:
                self.periodic['sync'].append(msg.timestamp)
            elif cob in self._hb:
                self.periodic[self._hb[cob]].append(msg.timestamp)
            for n in self.ids:
                if cob == 0x200 + n and len(msg.data) >= 6:
                    self.rpdo[n].append((msg.timestamp, struct.unpack_from('<l', msg.data, 2)[0]))
                elif cob == 0x80 + n and len(msg.data) >= 2 and any(msg.data):
                    self.emcy.append((msg.timestamp, n, int.from_bytes(msg.data[:2], 'little')))

    def gaps(self, t0: float) -> dict[str, dict[str, float | None]]:
        """Longest gap [ms] of each periodic frame on the bus, and when it ended [s after t0]."""
        out: dict[str, dict[str, float | None]] = {}
        for name, times in self.periodic.items():
            t = sorted(times)
            if len(t) < 2:
                out[name] = {'max_ms': None, 'at_s': None}
                continue
            d = [b - a for a, b in zip(t, t[1:])]
            i = max(range(len(d)), key=d.__getitem__)
            out[name] = {'max_ms': round(d[i] * 1e3, 1),
                         'at_s': round(t[i + 1] - t0, 3) if math.isfinite(t0) else None}
        return out

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)
        self.bus.shutdown()


#: A process of one thread at SCHED_FIFO 90 (if allowed) that sleeps 2 ms at a time and prints
#: every wake-up later than STALL_MIN: then the whole machine stood still (a virtual machine's
#: host took its CPUs, "steal" time), not one of the stack's processes.
STALL_MIN = 0.03   # [s]
_STALL_CODE = f"""
import sys, time
from rmpc_controller.runtime.processes import fifo_calling_thread
fifo_calling_thread(90, 'stall monitor')
while True:
    t = time.monotonic()
    time.sleep(0.002)
    d = time.monotonic() - t
    if d > {STALL_MIN}:
        print(time.time(), d, flush=True)
"""


class StallMonitor:
    """Machine stalls during a row (see ``_STALL_CODE``) and the CPUs' steal time."""

    def __init__(self) -> None:
        self.steal0 = _steal()
        self.proc = subprocess.Popen([sys.executable, '-c', _STALL_CODE],
                                     stdout=subprocess.PIPE, text=True, start_new_session=True)

    def result(self, t0: float) -> dict[str, Any]:
        """Stop; return the count, the longest stall [ms] and when it ended [s after t0]."""
        self.proc.terminate()
        out, _ = self.proc.communicate(timeout=5.0)
        stalls = [(float(a), float(b)) for a, b in (ln.split() for ln in out.split('\n') if ln)]
        worst = max(stalls, key=lambda x: x[1], default=None)
        steal = _steal()
        return {'count': len(stalls),
                'max_ms': round(worst[1] * 1e3, 1) if worst else 0.0,
                'at_s': round(worst[0] - t0, 3) if worst and math.isfinite(t0) else None,
                'steal_s': (round((steal - self.steal0) / os.sysconf('SC_CLK_TCK'), 2)
                            if steal is not None and self.steal0 is not None else None)}


def _steal() -> int | None:
    """Steal time of all CPUs [clock ticks] from /proc/stat (None where there is none)."""
    try:
        fields = Path('/proc/stat').read_text().split('\n', 1)[0].split()
        return int(fields[8])
    except (OSError, IndexError, ValueError):
        return None


class EStopBeat:
    """An operator's e-stop box: ``e_stop`` false at 10 Hz, from a node of its own.

    Started before the stack (a bridge with ``e_stop_timeout`` counts a silent e-stop as
    engaged from its activation on); ``on`` cleared makes it silent.
    """

    def __init__(self, domain_id: int, namespace: str) -> None:
        import rclpy
        from std_msgs.msg import Bool
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('e_stop_box', context=self.context, namespace=namespace)
        self.pub, self.msg = self.node.create_publisher(Bool, 'e_stop', 10), Bool(data=False)
        self.on = threading.Event()
        self.on.set()
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._beat, daemon=True, name='e_stop beat')
        self._th.start()

    def _beat(self) -> None:
        while not self._stop.wait(0.1):
            if self.on.is_set():
                self.pub.publish(self.msg)

    def close(self) -> None:
        import rclpy
        self._stop.set()
        self._th.join(1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
