"""The simulated drives and plant in a process of their own (``rmpc_drive_sim``'s entry point).

Real drives have processors of their own; the simulated ones must not stop when the
simulator's ROS node does. In one process they did: rclpy holds Python's GIL while a
reliable DDS write (``~/ground_truth``) waits for a slow subscriber, and then the simulated
drives answered no SYNC and sent no heartbeat (the bridge saw stale TPDOs and both drives'
heartbeats missing). So, as the bridge's CAN loop (:mod:`rmpc_controller.drive.can_process`),
:class:`SimProcess` runs :class:`~rmpc_controller.sim.plant.SimulatedBase` in a child process
(multiprocessing ``spawn``, no rclpy) that dies with its parent and ignores SIGINT/SIGTERM;
the node sends fault injections (:class:`Fault`) and receives the plant's true state
(:class:`Truth`, every ``publish_period``) and the EMCY codes and road statistics
(:class:`SimDiagnostics`, every second) through two queues of typed messages.

:class:`SimProcess` and the in-process :class:`~rmpc_controller.sim.plant.SimulatedBase` are
both a :class:`~rmpc_controller.sim.plant.SimulatedRobot`, the interface ``rmpc_drive_sim``
uses.
"""

from __future__ import annotations

import queue
import time
from typing import Any, NamedTuple

import numpy as np

from rmpc_controller.core.robot import WheelGeometry
from rmpc_controller.drive.can_process import CanLoopError
from rmpc_controller.runtime.processes import (
    Started,
    StartFailed,
    await_message,
    die_with_parent,
    fifo_calling_thread,
    ignore_stop_signals,
    spawn_child,
    stop_child,
)
from rmpc_controller.sim.plant import SimulatedBase, apply_fault, road_stats

#: [s] how long start-up waits for the simulated drives to be on the bus
START_TIMEOUT = 30.0


class Fault(NamedTuple):
    """node -> simulation: ``fault`` ('' / 'emcy' / 'mute') on the ``side`` drive."""

    side: str
    fault: str


class Stop(NamedTuple):
    """node -> simulation: end."""


class Truth(NamedTuple):
    """simulation -> node: the plant's true pose and velocities."""

    pose: tuple[float, float, float]
    v: float
    omega: float


class SimDiagnostics(NamedTuple):
    """simulation -> node: EMCY codes sent by drive name, the road's wheel statistics."""

    emcy: dict[str, list[int]]
    road: dict[str, Any]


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
        self._emcy: dict[str, list[int]] = {'left': [], 'right': []}
        self._road: dict[str, Any] = {}
        self.priority_note = ''

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Spawn the simulation; return once its drives are on the bus (or raise)."""
        self._proc.start()
        msg = await_message(self._proc, self._from_sim, (Started, StartFailed), timeout,
                            'the simulated drives', CanLoopError)
        if isinstance(msg, StartFailed):
            raise OSError(msg.message)
        self.priority_note = msg.note

    def apply_fault(self, side: str, fault: str) -> None:
        """``fault`` '' / 'emcy' / 'mute' on the ``side`` drive (as DriveSimNode._apply_fault)."""
        self._to_sim.put(Fault(side, fault))

    def poll(self) -> bool:
        """Take what the simulation sent; True if a new true state came."""
        fresh = False
        while True:
            try:
                msg = self._from_sim.get_nowait()
            except (queue.Empty, OSError, ValueError):
                return fresh
            if isinstance(msg, Truth):
                self.pose, self.v, self.omega = np.array(msg.pose), msg.v, msg.omega
                fresh = True
            elif isinstance(msg, SimDiagnostics):
                self._emcy, self._road = msg.emcy, msg.road

    def truth(self) -> tuple[np.ndarray, float, float]:
        """Return the latest true pose (a copy), v and omega the simulation sent."""
        return self.pose.copy(), self.v, self.omega

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY codes each drive had sent, as of the latest diagnostics."""
        return {name: list(codes) for name, codes in self._emcy.items()}

    def road_stats(self) -> dict[str, Any]:
        """Return the road's wheel statistics, as of the latest diagnostics."""
        return dict(self._road)

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def close(self) -> None:
        """Stop the simulation (its bus is closed by the child)."""
        stop_child(self._proc, (self._to_sim, self._from_sim), Stop())


def build_sim(bus, params: dict[str, Any], conditions, drive_kwargs: dict | None):
    """Build the simulated base of ``rmpc_drive_sim``'s parameters on ``bus``, faults applied."""
    p = params
    geometry = WheelGeometry(**{name: p[name] for name in WheelGeometry.schema()})
    sim = SimulatedBase(bus, p['left_node_id'], p['right_node_id'], geometry=geometry,
                        conditions=conditions, drive_kwargs=drive_kwargs)
    for side in ('left', 'right'):
        apply_fault(sim, side, p.get(f'{side}_fault', ''))
    return sim


def run_sim(params, conditions, drive_kwargs, requests, out, parent: int) -> None:
    """Body of the child process: the simulated base on its bus until stopped."""
    import logging

    from rmpc_controller.drive.bus import open_bus

    ignore_stop_signals()
    die_with_parent(parent)
    logging.basicConfig(format='[rmpc_drive_sim] %(message)s', level=logging.WARNING)
    note = fifo_calling_thread(int(params.get('thread_priority', 0)), 'simulated drives')
    p = params
    try:
        bus = open_bus(p['can_interface'], p['can_channel'], p['can_bitrate'])
    except Exception as exc:  # noqa: BLE001 - reported to the node
        out.put(StartFailed(type(exc).__name__, f'could not open the CAN bus: {exc}'))
        return
    sim = build_sim(bus, p, conditions, drive_kwargs)
    try:
        out.put(Started(note))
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
                if isinstance(msg, Stop):
                    return
                if isinstance(msg, Fault):
                    apply_fault(sim, msg.side, msg.fault)
        except queue.Empty:
            pass
        plant = sim.plant
        out.put(Truth(tuple(float(x) for x in plant.pose), float(plant.v), float(plant.omega)))
        now = time.monotonic()
        if now >= next_diag:
            out.put(SimDiagnostics(sim.emcy_sent(), road_stats(road)))
            next_diag = now + 1.0
        time.sleep(period)


__all__ = ['Fault', 'SimDiagnostics', 'SimProcess', 'Stop', 'Truth', 'build_sim', 'run_sim']
