"""The controller's goal, progress and staleness decisions, apart from ROS.

As Nav2 keeps its goal checker and progress checker apart from the controller server,
``rmpc_node`` asks these three small objects, and the tests ask them without a node:

- :class:`GoalChecker`: is the goal reached (position and heading within tolerance, robot
  stopped)?  Nav2's ``SimpleGoalChecker`` with ``stateful`` off, and its stopped velocities;
- :class:`StallChecker`: do the wheels follow the commands?  The last command asked for
  motion, the odometry reports the robot stopped, for ``timeout`` seconds: stalled (as Nav2's
  progress checker fails a goal that makes no progress);
- :func:`odometry_stale`: is the latest odometry older than the timeout?

Times are seconds of one clock (the node's), poses ``(x, y, theta)``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from rmpc_controller.core.chained import wrap_angle

__all__ = ['GoalChecker', 'StallChecker', 'odometry_stale']


@dataclass(frozen=True)
class GoalChecker:
    """Goal reached: |position error| <= xy, |heading error| <= yaw, and the robot stopped."""

    xy_goal_tolerance: float
    yaw_goal_tolerance: float
    trans_stopped_velocity: float
    rot_stopped_velocity: float

    def stopped(self, v: float, omega: float) -> bool:
        """Whether the velocities (v [m/s], omega [rad/s]) count as standing still."""
        return abs(v) <= self.trans_stopped_velocity and abs(omega) <= self.rot_stopped_velocity

    @staticmethod
    def distances(error: np.ndarray) -> tuple[float, float]:
        """(distance [m], |heading error| [rad]) of a pose error (x, y, theta)."""
        return math.hypot(error[0], error[1]), abs(float(wrap_angle(error[2])))

    def reached(self, error: np.ndarray, v: float, omega: float) -> bool:
        """Whether the pose ``error`` (to the goal) and the velocities count as arrived."""
        dist, yaw = self.distances(error)
        return dist <= self.xy_goal_tolerance and yaw <= self.yaw_goal_tolerance and \
            self.stopped(v, omega)


class StallChecker:
    """The wheels do not follow the commands (a blocked wheel, an obstacle, a dead drive).

    :meth:`update` is called every tick with the last command sent and whether the
    odometry shows the robot stopped; it returns how long the robot has been stalled once
    that reaches ``timeout`` (then the goal is to be aborted), else None.  A command that
    asks for no motion, a moving robot or ``timeout <= 0`` (off) clears it.
    """

    def __init__(self, timeout: float, trans_stopped_velocity: float,
                 rot_stopped_velocity: float) -> None:
        self.timeout = float(timeout)
        self.trans_stopped_velocity = float(trans_stopped_velocity)
        self.rot_stopped_velocity = float(rot_stopped_velocity)
        self.since: float | None = None

    def reset(self) -> None:
        """Forget a stall that began (a new goal, a dropped goal)."""
        self.since = None

    def update(self, now: float, command: tuple[float, float], stopped: bool) -> float | None:
        """Return the stalled time [s] once it reaches ``timeout``, else None."""
        v, omega = command
        moving_cmd = abs(v) > self.trans_stopped_velocity or abs(omega) > self.rot_stopped_velocity
        if not (moving_cmd and stopped) or self.timeout <= 0.0:
            self.since = None
            return None
        if self.since is None:
            self.since = now
            return None
        stalled_for = now - self.since
        return stalled_for if stalled_for >= self.timeout else None


def odometry_stale(last: float | None, now: float, timeout: float) -> bool:
    """Whether odometry received at ``last`` (None: never) is older than ``timeout`` at ``now``."""
    return last is None or now - last > timeout
