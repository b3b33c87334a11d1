"""The simulated drives and plant in a process of their own (``rmpc_drive_sim``'s entry point).

Real drives have processors of their own; the simulated ones must not stop when the
simulator's ROS node does. In one process they did: rclpy holds Python's GIL while a
reliable DDS write (``~/ground_truth``) waits for a slow subscriber, and then the simulated
drives answered no SYNC and sent no heartbeat (the bridge saw stale TPDOs and both drives'
heartbeats missing). So, as the bridge's CAN loop (:mod:`rmpc_controller.drive.can_process`),
:class:`SimProcess` runs :class:`~rmpc_controller.sim.plant.SimulatedBase` in a child process
(multiprocessing ``spawn``, no rclpy) that dies with its parent and ignores SIGINT/SIGTERM;
the node sends fault injections and receives the plant's true state (every
``publish_period``) and the EMCY codes and road statistics (every second) through two
queues.
"""

from __future__ import annotations

import queue
import signal
import time
from typing import Any

import numpy as np

from rmpc_controller.drive.can_process import (
    await_message,
    die_with_parent,
    set_fifo_priority,
    spawn_child,
    stop_child,
)
from rmpc_controller.sim.plant import SimulatedBase, WheelGeometry

#: [s] how long start-up waits for the simulated drives to be on the bus
START_TIMEOUT = 30.0


class SimProcess:
    """Proxy of a :class:`SimulatedBase` running in a child process.

    Parameters
    ----------
    params : dict
        ``DriveSimConfig.to_dict()`` (bus, node ids, geometry, ``publish_period``,
        ``thread_priority``).
    conditions, drive_kwargs
        As for :class:`SimulatedBase` (the road is pickled into the child).
    """

    def __init__(self, params: dict[str, Any], conditions, drive_kwargs: dict | None) -> None:
        self._proc, self._to_sim, self._from_sim = spawn_child(
            run_sim, (params, conditions, drive_kwargs), 'rmpc_drive_sim_drives')
        self.pose = np.zeros(3)
        self.v = 0.0
        self.omega = 0.0
        self.emcy: dict[str, list[int]] = {'left': [], 'right': []}
        self.road_stats: dict[str, Any] = {}
        self.priority_note = ''

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Spawn the simulation; return once its drives are on the bus (or raise)."""
        self._proc.start()
        msg = await_message(self._proc, self._from_sim, ('started', 'error'), timeout,
                            'the simulated drives')
        if msg[0] == 'error':
            raise OSError(msg[1])
        self.priority_note = msg[1]

    def apply_fault(self, side: str, fault: str) -> None:
        """``fault`` '' / 'emcy' / 'mute' on the ``side`` drive (as DriveSimNode._apply_fault)."""
        self._to_sim.put(('fault', side, fault))

    def poll(self) -> bool:
        """Take what the simulation sent; True if a new true state came."""
        fresh = False
        while True:
            try:
                msg = self._from_sim.get_nowait()
            except (queue.Empty, OSError, ValueError):
                return fresh
            if msg[0] == 'truth':
                self.pose, self.v, self.omega = np.array(msg[1]), msg[2], msg[3]
                fresh = True
            elif msg[0] == 'diag':
                self.emcy, self.road_stats = msg[1], msg[2]

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def close(self) -> None:
        """Stop the simulation (its bus is closed by the child)."""
        stop_child(self._proc, (self._to_sim, self._from_sim), ('stop',))


def build_sim(bus, params: dict[str, Any], conditions, drive_kwargs: dict | None):
    """Build the simulated base of ``rmpc_drive_sim``'s parameters on ``bus``, faults applied."""
    p = params
    geometry = WheelGeometry(p['wheel_radius'], p['wheel_separation'], p['gear_ratio'],
                             p['encoder_lines'], p['left_sign'], p['right_sign'])
    sim = SimulatedBase(bus, p['left_node_id'], p['right_node_id'], geometry=geometry,
                        conditions=conditions, drive_kwargs=drive_kwargs)
    for side in ('left', 'right'):
        apply_fault(sim, side, p.get(f'{side}_fault', ''))
    return sim


def apply_fault(sim, side: str, fault: str) -> None:
    """Inject ('emcy', 'mute') or clear ('') a simulated fault on one drive of ``sim``."""
    drive = sim.left if side == 'left' else sim.right
    if fault == 'emcy':
        drive.inject_fault(0x2310)
    elif fault == 'mute':
        drive.set_mute(True)
    else:
        drive.clear_fault_condition()
        drive.set_mute(False)


def road_stats(road) -> dict[str, Any]:
    """Return the road's wheel statistics (zeros for the ideal road)."""
    return {'road': getattr(getattr(road, 'spec', None), 'name', 'ideal'),
            'max_wheel_acceleration': float(getattr(road, 'max_wheel_acceleration', 0.0)),
            'sliding_time_s': float(getattr(road, 'sliding_time', 0.0)),
            'max_slip_speed': float(getattr(road, 'max_slip_speed', 0.0))}


def run_sim(params, conditions, drive_kwargs, requests, out, parent: int) -> None:
    """Body of the child process: the simulated base on its bus until stopped."""
    import logging

    from rmpc_controller.drive.bus import open_bus

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    die_with_parent(parent)
    logging.basicConfig(format='[rmpc_drive_sim] %(message)s', level=logging.WARNING)
    note = set_fifo_priority(int(params.get('thread_priority', 0)), 'simulated drives')
    p = params
    try:
        bus = open_bus(p['can_interface'], p['can_channel'], p['can_bitrate'])
    except Exception as exc:  # noqa: BLE001 - reported to the node
        out.put(('error', f'could not open the CAN bus: {exc}'))
        return
    sim = build_sim(bus, p, conditions, drive_kwargs)
    try:
        out.put(('started', note))
        _serve(sim, conditions, float(p['publish_period']), requests, out)
    finally:
        sim.close()
        bus.shutdown()


def _serve(sim, road, period: float, requests, out) -> None:
    next_diag = 0.0
    while True:
        try:
            while True:
                msg = requests.get_nowait()
                if msg[0] == 'stop':
                    return
                if msg[0] == 'fault':
                    apply_fault(sim, msg[1], msg[2])
        except queue.Empty:
            pass
        plant = sim.plant
        out.put(('truth', tuple(float(x) for x in plant.pose), float(plant.v),
                 float(plant.omega)))
        now = time.monotonic()
        if now >= next_diag:
            out.put(('diag', {d.name: list(d.emcy_sent) for d in sim.drives}, road_stats(road)))
            next_diag = now + 1.0
        time.sleep(period)


__all__ = ['SimProcess', 'apply_fault', 'build_sim', 'road_stats', 'run_sim']
