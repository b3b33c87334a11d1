"""Baseline posture law to compare the RMPC with: the polar-coordinate law (numpy only).

Aicardi, Casalino, Bicchi and Balestrino, "Closed loop steering of unicycle-like vehicles via
Lyapunov techniques", IEEE Robotics & Automation Magazine 2(1), 1995, in its usual form with
the goal at the origin and heading 0. For the pose (x, y, theta) in the goal frame::

    rho   = hypot(x, y)                 distance to the goal
    psi   = atan2(-y, -x)               direction of the goal seen from the robot
    a     = wrap(psi - theta)           the goal's bearing in the robot frame
    v     = k_rho rho cos(a)
    omega = k_a a + k_rho (sin(a) cos(a) / a) (a + k_b psi)

with sin(a) cos(a) / a -> 1 at a = 0. No reversing variant: the law steers the robot's front
towards the goal (v < 0 only while the goal is behind it). At rho = 0 the bearing is undefined and
psi = 0 is taken (the law then only turns the robot to heading 0). ``rmpc_sim --baseline
polar`` applies the same curvature-preserving saturation as to the RMPC
(:func:`~rmpc_controller.core.kinematics.saturate_curvature`).
"""

from __future__ import annotations

import numpy as np

from rmpc_controller.core.chained import wrap_angle

__all__ = ['POLAR_GAINS', 'polar_law']

#: the usual gains (k_rho, k_a, k_b) of the polar law
POLAR_GAINS = (1.0, 3.0, 2.0)


def polar_law(err, k_rho: float = POLAR_GAINS[0], k_a: float = POLAR_GAINS[1],
              k_b: float = POLAR_GAINS[2]) -> tuple[np.ndarray, np.ndarray]:
    """Return the polar law's command (v, omega), unsaturated, for poses in the goal frame.

    Parameters
    ----------
    err : array_like, shape (..., 3)
        Pose ``[x, y, theta]`` in the goal frame [m, m, rad] (e.g. from
        :func:`~rmpc_controller.core.chained.pose_error`).
    k_rho, k_a, k_b : float
        Gains (default: 1, 3, 2).

    Returns
    -------
    v, omega : numpy.ndarray, shape (...)
        Linear [m/s] and angular [rad/s] velocity.
    """
    err = np.asarray(err, float)
    if err.shape[-1:] != (3,):
        raise ValueError(f'err must have shape (..., 3), got {err.shape}')
    x, y, theta = err[..., 0], err[..., 1], err[..., 2]
    rho = np.hypot(x, y)
    # + 0.0 turns -0.0 into 0.0, so that rho = 0 gives psi = atan2(0, 0) = 0, not -pi
    psi = np.arctan2(-y + 0.0, -x + 0.0)
    a = wrap_angle(psi - theta)
    v = k_rho * rho * np.cos(a)
    sc_over_a = np.sinc(2.0 * a / np.pi)   # sin(a) cos(a) / a = sin(2a) / (2a)
    omega = k_a * a + k_rho * sc_over_a * (a + k_b * psi)
    return v, omega
