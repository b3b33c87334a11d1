"""Input-delay compensation: the pose at the moment a command computed now reaches the wheels.

The odometry that a tick reads was measured at its stamp ``t_o``; the command the tick
computes is published ``c`` later (the tick's own time) and the wheels follow it ``delay``
after that (the bus cycle, the drive's response). Over ``[t_o, now + c + delay]`` the robot
keeps moving under the commands already sent, so the MPC starts from the pose predicted for
``now + c + delay`` instead of the measured one. This is the input-delay compensation of
Autoware's MPC controllers (their ``input_delay``); without it a loop whose latency is a
large part of the period rings about the goal.

The prediction integrates the unicycle exactly (:func:`~rmpc_controller.core.kinematics.
integrate_arcs`) under the commands of :class:`CommandHistory`: at time ``tau`` the
wheels turn at the last command sent at or before ``tau - delay`` (zero before any).
"""

from __future__ import annotations

from collections import deque
import math

import numpy as np

from rmpc_controller.core.kinematics import integrate_arcs

__all__ = ['CommandHistory']


class CommandHistory:
    """The commands sent to the wheels with their times, to predict the pose over the latency.

    Parameters
    ----------
    keep : float
        Commands older than this before the newest one are dropped, except the last one
        before that time (it is still in effect) [s], > 0.
    """

    def __init__(self, keep: float) -> None:
        if not (math.isfinite(keep) and keep > 0.0):
            raise ValueError(f'keep (={keep}) must be finite and > 0')
        self.keep = float(keep)
        self._sent: deque[tuple[float, float, float]] = deque()

    def __len__(self) -> int:
        return len(self._sent)

    def clear(self) -> None:
        """Forget every command (the wheels are taken as standing before the next one)."""
        self._sent.clear()

    def sent(self, t: float, v: float, omega: float) -> None:
        """Record the command ``(v, omega)`` [m/s, rad/s] sent at ``t`` [s].

        A time before the newest one (a clock reset) clears the history first.
        """
        if not all(map(math.isfinite, (t, v, omega))):
            raise ValueError(f'command (t, v, omega) = {(t, v, omega)} must be finite')
        if self._sent and t < self._sent[-1][0]:
            self._sent.clear()
        self._sent.append((float(t), float(v), float(omega)))
        while len(self._sent) >= 2 and self._sent[1][0] <= t - self.keep:
            self._sent.popleft()

    def twist_at(self, tau: float) -> tuple[float, float]:
        """Return the command the wheels follow at ``tau`` with no delay: the last one sent."""
        vw = (0.0, 0.0)
        for t, v, w in self._sent:
            if t > tau:
                break
            vw = (v, w)
        return vw

    def predict(self, pose, t_from: float, t_to: float, delay: float = 0.0) -> np.ndarray:
        """Integrate ``pose`` from ``t_from`` to ``t_to`` under the commands sent.

        At time ``tau`` the wheels follow the last command sent at or before ``tau - delay``.

        Parameters
        ----------
        pose : array_like, shape (3,)
            Pose at ``t_from`` [m, m, rad].
        t_from, t_to : float
            Interval [s]; ``t_to <= t_from`` returns the pose unchanged.
        delay : float
            Input delay [s], >= 0.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The pose at ``t_to``, heading wrapped to (-pi, pi].
        """
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f'delay (={delay}) must be finite and >= 0')
        pose = np.asarray(pose, float).reshape(3)
        if not t_to > t_from:
            return pose.copy()
        segments = []   # (v, omega, duration) in turn over [t_from, t_to]
        tau, vw = t_from, (0.0, 0.0)
        for t, v, w in self._sent:
            t_act = t + delay   # the wheels take the command up
            if t_act <= tau:
                vw = (v, w)
                continue
            if t_act >= t_to:
                break
            segments.append((*vw, t_act - tau))
            tau, vw = t_act, (v, w)
        segments.append((*vw, t_to - tau))
        return integrate_arcs(pose, segments)
