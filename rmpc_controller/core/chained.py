"""Pose error and the chained-form coordinates of the unicycle (paper eqs. 3 and 9).

A differential-drive robot at pose ``(x, y, theta)`` (metres, metres, radians) in the
frame of its goal obeys the unicycle kinematics

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega.

With the coordinates (paper eq. 3)

    x1 = theta,  xi1 = x sin(theta) - y cos(theta),  xi2 = x cos(theta) + y sin(theta)

and the inputs ``u1 = omega``, ``u2 = v - omega xi1`` (inverse: paper eq. 9) it becomes
the chained system

    x1' = u1,  xi1' = u1 xi2,  xi2' = u2.

All functions are numpy only and vectorised over leading dimensions. Non-finite inputs
raise ``ValueError`` naming the argument.
"""

import numpy as np

__all__ = [
    'as_finite_array',
    'chained_to_unicycle',
    'from_chained',
    'pose_error',
    'to_chained',
    'unicycle_to_chained',
    'wrap_angle',
    'wrap_finite',
]


def as_finite_array(name, value, last_dim=None):
    """Convert ``value`` to a float array and check that every entry is finite.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like
        Value to check.
    last_dim : int, optional
        If given, the required size of the last axis (e.g. 3 for a pose).

    Returns
    -------
    numpy.ndarray
        ``value`` as a float64 array (a new array or a view).

    Raises
    ------
    ValueError
        If ``value`` is not numeric, has the wrong last axis, or holds NaN or inf.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric, got {value!r}') from exc
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise ValueError(f'{name} must have shape (..., {last_dim}), got shape {arr.shape}')
    bad = ~np.isfinite(arr)
    if np.any(bad):
        if arr.ndim == 0:
            raise ValueError(f'{name} must be finite, got {float(arr)!r}')
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f'{name} must be finite, got {float(arr[index])!r} at index {index}')
    return arr


def _out(arr):
    """Return a Python float for a 0-d array, the array otherwise."""
    return float(arr) if np.ndim(arr) == 0 else arr


def wrap_angle(a):
    """Wrap angles to the interval (-pi, pi].

    Parameters
    ----------
    a : float or array_like
        Angle(s) [rad].

    Returns
    -------
    float or numpy.ndarray
        Equivalent angle(s) in (-pi, pi] [rad]; a float for scalar input. ``pi`` and
        ``-pi`` both map to ``pi``.

    Raises
    ------
    ValueError
        If ``a`` holds NaN or inf.
    """
    return _out(wrap_finite(as_finite_array('a', a)))


def wrap_finite(a):
    """:func:`wrap_angle` of a float array known to be finite (no check); an array."""
    w = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod may round up to exactly 2 pi, which would give -pi: move it to +pi.
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def pose_error(pose, goal):
    """Express the robot pose in the goal frame.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        Robot pose ``[x, y, theta]`` in the world (odom) frame [m, m, rad].
    goal : array_like, shape (..., 3)
        Goal pose ``[x, y, theta]`` in the same frame [m, m, rad]; broadcast against
        ``pose``.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        ``[x, y, theta]`` of the robot in the goal frame [m, m, rad]: ``x`` along the
        goal heading, ``y`` to its left, ``theta`` the heading error wrapped to
        (-pi, pi].

    Raises
    ------
    ValueError
        If an input is not of shape (..., 3) or holds NaN or inf.
    """
    pose = as_finite_array('pose', pose, last_dim=3)
    goal = as_finite_array('goal', goal, last_dim=3)
    dx = pose[..., 0] - goal[..., 0]
    dy = pose[..., 1] - goal[..., 1]
    c = np.cos(goal[..., 2])
    s = np.sin(goal[..., 2])
    out = np.empty(np.broadcast_shapes(pose.shape, goal.shape))
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = wrap_finite(pose[..., 2] - goal[..., 2])
    return out


def to_chained(err):
    """Map a pose (in the goal frame) to chained coordinates (paper eq. 3).

    Parameters
    ----------
    err : array_like, shape (..., 3)
        Pose ``[x, y, theta]`` in the goal frame [m, m, rad], e.g. from
        :func:`pose_error`.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        ``[x1, xi1, xi2]`` with ``x1 = theta`` [rad],
        ``xi1 = x sin(theta) - y cos(theta)`` [m] and
        ``xi2 = x cos(theta) + y sin(theta)`` [m].

    Raises
    ------
    ValueError
        If ``err`` is not of shape (..., 3) or holds NaN or inf.
    """
    err = as_finite_array('err', err, last_dim=3)
    x, y, th = err[..., 0], err[..., 1], err[..., 2]
    c = np.cos(th)
    s = np.sin(th)
    out = np.empty(err.shape)
    out[..., 0] = th
    out[..., 1] = x * s - y * c
    out[..., 2] = x * c + y * s
    return out


def from_chained(chi):
    """Map chained coordinates back to a pose (inverse of :func:`to_chained`).

    Parameters
    ----------
    chi : array_like, shape (..., 3)
        ``[x1, xi1, xi2]`` [rad, m, m].

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        Pose ``[x, y, theta]`` [m, m, rad] with ``theta = x1`` (not wrapped),
        ``x = xi1 sin(theta) + xi2 cos(theta)``, ``y = -xi1 cos(theta) + xi2 sin(theta)``.

    Raises
    ------
    ValueError
        If ``chi`` is not of shape (..., 3) or holds NaN or inf.
    """
    chi = as_finite_array('chi', chi, last_dim=3)
    th, xi1, xi2 = chi[..., 0], chi[..., 1], chi[..., 2]
    c = np.cos(th)
    s = np.sin(th)
    return np.stack([xi1 * s + xi2 * c, -xi1 * c + xi2 * s, th], axis=-1)


def chained_to_unicycle(u1, u2, xi1):
    """Convert chained inputs to a unicycle twist (paper eq. 9).

    Parameters
    ----------
    u1 : float or array_like
        Chained input ``u1`` [rad/s].
    u2 : float or array_like
        Chained input ``u2`` [m/s].
    xi1 : float or array_like
        Chained coordinate ``xi1`` [m] at which the inputs apply.

    Returns
    -------
    v : float or numpy.ndarray
        Linear velocity ``v = u2 + u1 xi1`` [m/s].
    omega : float or numpy.ndarray
        Angular velocity ``omega = u1`` [rad/s].

    Raises
    ------
    ValueError
        If an input holds NaN or inf.
    """
    u1 = as_finite_array('u1', u1)
    u2 = as_finite_array('u2', u2)
    xi1 = as_finite_array('xi1', xi1)
    v, omega = np.broadcast_arrays(u2 + u1 * xi1, u1)
    return _out(np.array(v)), _out(np.array(omega))


def unicycle_to_chained(v, omega, xi1):
    """Convert a unicycle twist to chained inputs (inverse of :func:`chained_to_unicycle`).

    Parameters
    ----------
    v : float or array_like
        Linear velocity [m/s].
    omega : float or array_like
        Angular velocity [rad/s].
    xi1 : float or array_like
        Chained coordinate ``xi1`` [m].

    Returns
    -------
    u1 : float or numpy.ndarray
        ``u1 = omega`` [rad/s].
    u2 : float or numpy.ndarray
        ``u2 = v - omega xi1`` [m/s].

    Raises
    ------
    ValueError
        If an input holds NaN or inf.
    """
    v = as_finite_array('v', v)
    omega = as_finite_array('omega', omega)
    xi1 = as_finite_array('xi1', xi1)
    u1, u2 = np.broadcast_arrays(omega, v - omega * xi1)
    return _out(np.array(u1)), _out(np.array(u2))
