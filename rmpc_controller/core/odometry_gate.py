"""Odometry that cannot be the robot's motion: out of order, from the future, or a jump.

``rmpc_node`` holds its goal in the odometry frame, so an odometry that restarts (a respawned
bridge starts again at the origin, a localisation stack resets ``odom``) would make it drive
to a point that is now somewhere else.  :class:`OdometryGate` compares each message with the
last one it accepted:

- ``'old'``: stamped before the last one (out of order, or a clock that went back): rejected;
- ``'future'``: stamped more than ``timeout`` after the receiver's clock: rejected;
- ``'jump'``: the pose moved farther, or turned more, than the robot can in the time between
  the stamps (``slack`` times ``v_max`` and ``omega_max``, plus ``margin_m`` and
  ``margin_rad`` for the odometry's own noise; stamps closer than ``min_dt`` count as
  ``min_dt`` apart: a source that stamps at publish time and was held up a moment carries in
  one message more motion than its stamps say), or it is back at the origin exactly from
  farther than ``margin_m`` (a reset: a respawned bridge after a gap in which the bound alone
  would allow it): accepted as the new reference, and the receiver is to stop and drop its
  goal;
- ``'ok'``.

A message without a stamp (zero) is taken at its receive time.  Times are seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from rmpc_controller.core.chained import wrap_angle

__all__ = ['OdometryGate']


@dataclass
class OdometryGate:
    """The checks of the module docstring, for one odometry source."""

    v_max: float
    omega_max: float
    timeout: float
    slack: float = 1.5
    margin_m: float = 0.05
    margin_rad: float = 0.05
    min_dt: float = 0.1
    last_stamp: float | None = field(default=None, init=False)
    last_pose: np.ndarray | None = field(default=None, init=False)
    #: (distance [m], turn [rad], time [s]) of the last jump
    last_jump: tuple[float, float, float] | None = field(default=None, init=False)

    def reset(self) -> None:
        """Forget the last message (a clock reset: the next one is taken as it is)."""
        self.last_stamp = self.last_pose = None

    def check(self, stamp: float | None, pose: np.ndarray, now: float) -> str:
        """Return 'ok', 'old', 'future' or 'jump' for a message (see the module docstring)."""
        t = now if not stamp else stamp
        if self.last_stamp is not None and t < self.last_stamp:
            return 'old'
        if t > now + self.timeout:
            return 'future'
        verdict = 'ok'
        if self.last_pose is not None:
            dt = max(t - self.last_stamp, self.min_dt)
            dist = math.hypot(pose[0] - self.last_pose[0], pose[1] - self.last_pose[1])
            turn = abs(float(wrap_angle(pose[2] - self.last_pose[2])))
            reset = not np.any(pose) and np.any(np.abs(self.last_pose[:2]) > self.margin_m)
            if reset or dist > self.slack * self.v_max * dt + self.margin_m or \
                    turn > self.slack * self.omega_max * dt + self.margin_rad:
                verdict = 'jump'
                self.last_jump = (dist, turn, dt)
        self.last_stamp, self.last_pose = t, np.array(pose, float)
        return verdict
