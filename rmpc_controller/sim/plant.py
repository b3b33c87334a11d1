"""The robot plant and a simulated base: two simulated drives driving a unicycle.

:class:`UnicyclePlant` integrates the pose exactly (circular arcs, via
:func:`rmpc_controller.core.kinematics.integrate_unicycle`) from the two wheels' ground speeds.
:class:`RoadConditions` is the hook for slip, slope, roughness and payload; the base class is
an ideal flat road with no slip. :class:`Road` fills the hooks in from a :class:`RoadSpec`
(``roads:`` in config/scenarios.yaml): friction-limited rolling with creep slip (smooth tile),
bumps that load the motors and a varying rolling radius (rough concrete), gravity along the
heading (slope) and rolling resistance. The payload enters through :func:`motor_acceleration`:
the same motors accelerate a heavier robot less, and a slope takes part of their torque.

:class:`SimulatedBase` puts two :class:`~rmpc_controller.sim.drive_sim.DriveSim` on one
canopen network and steps both drives and the plant on each SYNC, *before* the drives send
their TPDOs, so the plant pose is always consistent with the positions the master receives.
It and :class:`~rmpc_controller.sim.sim_process.SimProcess` (the same in a child process) are
both a :class:`SimulatedRobot`, the interface ``rmpc_drive_sim`` uses.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Protocol

import can
import canopen
import numpy as np

from rmpc_controller.core.kinematics import body_twist, integrate_unicycle
from rmpc_controller.core.robot import WheelGeometry
from rmpc_controller.sim.drive_sim import SYNC_COB_ID, DriveSim
from rmpc_controller.sim.road import (  # noqa: F401
    GRAVITY,
    MotorSpec,
    Road,
    RoadConditions,
    RoadSpec,
    motor_acceleration,
)

LOG = logging.getLogger(__name__)

NOTIFIER_CYCLE = 0.1  # [s] receive timeout of the notifier thread



class SimulatedRobot(Protocol):
    """What ``rmpc_drive_sim`` uses of a simulated robot (in this process or in a child)."""

    def poll(self) -> bool:
        """Take the latest state; True if there is a new true state."""

    def truth(self) -> tuple[np.ndarray, float, float]:
        """Return the plant's true pose (x, y, theta; a copy), v and omega."""

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY error codes each drive has sent, by drive name."""

    def apply_fault(self, side: str, fault: str) -> None:
        """Inject ('emcy', 'mute') or clear ('') a simulated fault on one drive."""

    def road_stats(self) -> dict[str, Any]:
        """Return the road's wheel statistics (zeros for the ideal road)."""

    def close(self) -> None:
        """Stop the drives and the plant."""


class UnicyclePlant:
    """Planar pose of the robot, integrated exactly from the wheel ground speeds.

    Parameters
    ----------
    wheel_separation : float
        Distance between the wheel contact points [m].
    pose : array_like, shape (3,)
        Initial ``[x, y, theta]`` [m, m, rad].
    conditions : RoadConditions, optional
        Road / load hooks; default ideal.
    """

    def __init__(self, wheel_separation: float, pose=(0.0, 0.0, 0.0),
                 conditions: RoadConditions | None = None) -> None:
        self.wheel_separation = float(wheel_separation)
        self.pose = np.asarray(pose, dtype=float).copy()
        self.conditions = conditions or RoadConditions()
        self.time = 0.0
        self.v = 0.0
        self.omega = 0.0

    def step(self, v_left: float, v_right: float, dt: float) -> np.ndarray:
        """Advance by ``dt`` [s] with constant wheel surface speeds [m/s]; return the pose."""
        if dt <= 0.0:
            return self.pose
        g_left, g_right = self.conditions.ground_speeds(v_left, v_right, self.pose, dt)
        self.v, self.omega = body_twist(g_left, g_right, self.wheel_separation)
        self.pose = integrate_unicycle(self.pose, self.v, self.omega, dt)
        self.time += dt
        return self.pose


class SimulatedBase:
    """Two simulated Elmo drives and the plant on one python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        The simulation side's bus endpoint (owned by the caller; not shut down here).
    left_node_id, right_node_id : int
        Node ids of the drives.
    geometry : WheelGeometry
        Wheel radius, separation, gear, encoder and per-side signs.
    object_dictionary : callable, optional
        ``node_id -> canopen.ObjectDictionary`` (default: the project's own dictionary).
    conditions : RoadConditions, optional
        Road / load hooks for the plant.
    drive_kwargs : dict, optional
        Extra keyword arguments for both :class:`DriveSim`.
    """

    def __init__(self, bus: can.BusABC, left_node_id: int = 1, right_node_id: int = 2, *,
                 geometry: WheelGeometry | None = None,
                 object_dictionary: Callable[[int], canopen.ObjectDictionary] | None = None,
                 conditions: RoadConditions | None = None,
                 drive_kwargs: dict | None = None) -> None:
        self.geometry = geometry or WheelGeometry()
        self.plant = UnicyclePlant(self.geometry.wheel_separation, conditions=conditions)
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE  # bounds the time a shutdown waits
        self.network.connect()
        kwargs = dict(drive_kwargs or {})
        kwargs['own_clock'] = False
        ods = {n: object_dictionary(n) if object_dictionary else None
               for n in (left_node_id, right_node_id)}
        self._lock = threading.RLock()
        self.left = DriveSim(self.network, left_node_id, name='left',
                             object_dictionary=ods[left_node_id], **kwargs)
        self.right = DriveSim(self.network, right_node_id, name='right',
                              object_dictionary=ods[right_node_id], **kwargs)
        cond = self.plant.conditions
        cpm = self.geometry.counts_per_metre
        signs = {'left': self.geometry.left_sign, 'right': self.geometry.right_sign}

        def load(side: str) -> Callable[[DriveSim], float]:
            sign = signs[side]
            # m/s^2 forward (the road's convention) -> counts/s^2 in the drive's direction
            return lambda d: sign * cpm * cond.load_acceleration(
                side, self.plant.pose, sign * d.velocity / cpm, sign * d.position / cpm)
        self.left.load_acceleration = load('left')
        self.right.load_acceleration = load('right')
        self.network.subscribe(SYNC_COB_ID, self._on_sync)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._free_run, name='simbase-clock', daemon=True)
        self._thread.start()

    @property
    def drives(self) -> tuple[DriveSim, DriveSim]:
        """The left and right simulated drives."""
        return self.left, self.right

    def _step(self, dt: float) -> None:
        g = self.geometry
        cpm = g.counts_per_metre
        d_left = self.left.step(dt)
        d_right = self.right.step(dt)
        if dt > 0.0:
            self.plant.step(g.left_sign * d_left / cpm / dt, g.right_sign * d_right / cpm / dt,
                            dt)

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._lock:
            dt = self.left.sync_dt()
            self.right.sync_dt()
            self._step(dt)
            self.left.transmit_tpdos()
            self.right.transmit_tpdos()

    def _free_run(self) -> None:
        while not self._stop.wait(0.005):
            try:
                with self._lock:
                    elapsed = self.left.free_run_due()
                    if elapsed:
                        self._step(min(elapsed, 0.1))
            except Exception:
                LOG.exception('simulated base clock')

    # -- SimulatedRobot --------------------------------------------------------------------
    def poll(self) -> bool:
        """Return True: the plant in this process is always current."""
        return True

    def truth(self) -> tuple[np.ndarray, float, float]:
        """Return the plant's true pose (a copy), v and omega."""
        plant = self.plant
        return plant.pose.copy(), plant.v, plant.omega

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY error codes each drive has sent so far, by drive name."""
        return {d.name: list(d.emcy_sent) for d in self.drives}

    def apply_fault(self, side: str, fault: str) -> None:
        """Inject ('emcy', 'mute') or clear ('') a simulated fault on one drive."""
        apply_fault(self, side, fault)

    def road_stats(self) -> dict[str, Any]:
        """Return the road's wheel statistics (zeros for the ideal road)."""
        return road_stats(self.plant.conditions)

    def close(self) -> None:
        """Stop the drives' threads and heartbeats and the network notifier (not the bus)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for drive in self.drives:
            drive.close()
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)

    def __enter__(self) -> 'SimulatedBase':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def apply_fault(sim: SimulatedBase, side: str, fault: str) -> None:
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


def wait_until(predicate: Callable[[], bool], timeout: float, poll: float = 0.002) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` [s] passes; return its last value."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return bool(predicate())
        time.sleep(poll)
