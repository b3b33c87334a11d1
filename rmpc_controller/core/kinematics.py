"""Differential-drive kinematics: saturation, wheel speeds, exact-arc integration.

Units: metres, seconds, radians. ``v`` is the forward speed of the axle midpoint
[m/s], ``omega`` the yaw rate [rad/s] (positive counter-clockwise), and the wheel
separation ``wheel_separation`` the distance between the wheel contact points [m].
All functions are numpy only and vectorised; scalar inputs give Python floats.
"""

import math

import numpy as np

from rmpc_controller.core.chained import as_finite_array, wrap_angle

__all__ = [
    'body_twist',
    'integrate_arcs',
    'integrate_diff_drive',
    'integrate_unicycle',
    'limit_wheel_acceleration',
    'saturate_curvature',
    'wheel_speeds',
]

# Below this |heading change| [rad] the arc factors use their Taylor series.
_SERIES_THRESHOLD = 1e-3


def _out(arr):
    """Return a Python float for a 0-d array, the array otherwise."""
    return float(arr) if np.ndim(arr) == 0 else arr


def _positive(name, value):
    """Return ``value`` as a float array, checking it is finite and > 0."""
    arr = as_finite_array(name, value)
    if np.any(arr <= 0.0):
        raise ValueError(f'{name} must be > 0, got {value!r}')
    return arr


def saturate_curvature(v, omega, v_max, omega_max):
    """Scale a twist into the velocity limits while keeping its curvature.

    The paper's saturation: with ``rho = max(1, |omega|/omega_max, |v|/v_max)``
    the result is ``(v/rho, omega/rho)``. A twist already inside the limits is
    returned unchanged; otherwise both components shrink by the same factor, so
    the path curvature ``omega/v`` (and the direction of travel) is preserved.

    Parameters
    ----------
    v : float or array_like
        Linear velocity [m/s].
    omega : float or array_like
        Angular velocity [rad/s]; broadcast against ``v``.
    v_max : float or array_like
        Limit on ``|v|`` [m/s], > 0.
    omega_max : float or array_like
        Limit on ``|omega|`` [rad/s], > 0.

    Returns
    -------
    v_c : float or numpy.ndarray
        Saturated linear velocity [m/s], ``|v_c| <= v_max``.
    omega_c : float or numpy.ndarray
        Saturated angular velocity [rad/s], ``|omega_c| <= omega_max``.

    Raises
    ------
    ValueError
        If a limit is not > 0, or an input holds NaN or inf.
    """
    if all(type(a) is float for a in (v, omega, v_max, omega_max)) and \
            math.isfinite(v) and math.isfinite(omega) and \
            0.0 < v_max < math.inf and 0.0 < omega_max < math.inf:
        # scalars (the nodes' case): the same arithmetic without the array checks
        rho = max(1.0, max(abs(omega) / omega_max, abs(v) / v_max))
        return v / rho, omega / rho
    v = as_finite_array('v', v)
    omega = as_finite_array('omega', omega)
    v_max = _positive('v_max', v_max)
    omega_max = _positive('omega_max', omega_max)
    rho = np.maximum(1.0, np.maximum(np.abs(omega) / omega_max, np.abs(v) / v_max))
    v_c, omega_c = np.broadcast_arrays(v / rho, omega / rho)
    return _out(np.array(v_c)), _out(np.array(omega_c))


def wheel_speeds(v, omega, wheel_separation):
    """Convert a body twist to wheel surface speeds.

    Parameters
    ----------
    v : float or array_like
        Linear velocity [m/s].
    omega : float or array_like
        Angular velocity [rad/s].
    wheel_separation : float
        Distance between the wheels ``L`` [m], > 0.

    Returns
    -------
    v_left : float or numpy.ndarray
        Left wheel speed ``v - omega L / 2`` [m/s].
    v_right : float or numpy.ndarray
        Right wheel speed ``v + omega L / 2`` [m/s].

    Raises
    ------
    ValueError
        If ``wheel_separation`` is not > 0, or an input holds NaN or inf.
    """
    v = as_finite_array('v', v)
    omega = as_finite_array('omega', omega)
    half = 0.5 * _positive('wheel_separation', wheel_separation)
    v_left, v_right = np.broadcast_arrays(v - omega * half, v + omega * half)
    return _out(np.array(v_left)), _out(np.array(v_right))


def body_twist(v_left, v_right, wheel_separation):
    """Convert wheel surface speeds to a body twist (inverse of :func:`wheel_speeds`).

    Parameters
    ----------
    v_left : float or array_like
        Left wheel speed [m/s].
    v_right : float or array_like
        Right wheel speed [m/s].
    wheel_separation : float
        Distance between the wheels ``L`` [m], > 0.

    Returns
    -------
    v : float or numpy.ndarray
        Linear velocity ``(v_left + v_right) / 2`` [m/s].
    omega : float or numpy.ndarray
        Angular velocity ``(v_right - v_left) / L`` [rad/s].

    Raises
    ------
    ValueError
        If ``wheel_separation`` is not > 0, or an input holds NaN or inf.
    """
    v_left = as_finite_array('v_left', v_left)
    v_right = as_finite_array('v_right', v_right)
    sep = _positive('wheel_separation', wheel_separation)
    v, omega = np.broadcast_arrays(0.5 * (v_left + v_right), (v_right - v_left) / sep)
    return _out(np.array(v)), _out(np.array(omega))


def limit_wheel_acceleration(target, previous, a_max, dt):
    """Move wheel speeds toward a target with bounded acceleration.

    Each wheel may change by at most ``a_max * dt``. When the target is farther
    than that, both wheels' changes are scaled by the same factor
    ``s = a_max dt / max(|dv_left|, |dv_right|)`` (``0 < s < 1``), so the step goes
    along the straight line from ``previous`` to ``target`` in wheel-speed space:
    the ratio of the two wheel accelerations is the target's, and when
    ``previous`` has the target's curvature (e.g. from rest, or the same path at
    another speed) the result keeps that curvature exactly, instead of the
    distortion that clipping each wheel on its own would cause.

    Parameters
    ----------
    target : array_like, shape (..., 2)
        Commanded ``[v_left, v_right]`` [m/s].
    previous : array_like, shape (..., 2)
        Wheel speeds sent at the previous step [m/s].
    a_max : float
        Largest wheel acceleration [m/s^2], > 0.
    dt : float
        Time step [s], > 0.

    Returns
    -------
    numpy.ndarray, shape (..., 2)
        ``[v_left, v_right]`` to send now [m/s]; equal to ``target`` if it is
        reachable within ``dt``.

    Raises
    ------
    ValueError
        If ``a_max`` or ``dt`` is not > 0, or an input is not of shape (..., 2) or
        holds NaN or inf.
    """
    target = as_finite_array('target', target, last_dim=2)
    previous = as_finite_array('previous', previous, last_dim=2)
    step = _positive('a_max', a_max) * _positive('dt', dt)
    delta = target - previous
    largest = np.max(np.abs(delta), axis=-1, keepdims=True)
    # Scale only where the largest change exceeds the step; no division by ~0.
    over = largest > step
    scale = np.where(over, step / np.where(over, largest, 1.0), 1.0)
    return previous + scale * delta


def _arc_factors(phi):
    """Return ``sin(phi)/phi`` and ``(1 - cos(phi))/phi``, with series near 0."""
    small = np.abs(phi) < _SERIES_THRESHOLD
    safe = np.where(small, 1.0, phi)
    p2 = phi * phi
    s_series = 1.0 - p2 / 6.0 + p2 * p2 / 120.0
    c_series = phi * (0.5 - p2 / 24.0 + p2 * p2 / 720.0)
    half = 0.5 * safe
    s_exact = np.sin(safe) / safe
    c_exact = 2.0 * np.sin(half) ** 2 / safe  # = (1 - cos phi)/phi without cancellation
    return np.where(small, s_series, s_exact), np.where(small, c_series, c_exact)


def _arc(pose, ds, dtheta):
    """Advance ``pose`` along a circular arc of length ``ds`` turning by ``dtheta``."""
    th = pose[..., 2]
    s_fac, c_fac = _arc_factors(dtheta)
    c = np.cos(th)
    s = np.sin(th)
    x = pose[..., 0] + ds * (c * s_fac - s * c_fac)
    y = pose[..., 1] + ds * (s * s_fac + c * c_fac)
    th_new = np.asarray(wrap_angle(th + dtheta))
    x, y, th_new = np.broadcast_arrays(x, y, th_new)
    return np.stack([x, y, th_new], axis=-1)


def integrate_unicycle(pose, v, omega, dt):
    """Integrate the unicycle exactly over ``dt`` with a constant twist.

    With ``phi = omega dt`` the robot moves along a circular arc (a straight line
    for ``omega = 0``):
    ``x += v dt (cos(theta) sin(phi)/phi - sin(theta) (1 - cos(phi))/phi)``,
    ``y += v dt (sin(theta) sin(phi)/phi + cos(theta) (1 - cos(phi))/phi)``,
    ``theta += phi``. For ``|phi| < 1e-3`` the two factors use their Taylor
    series, so there is no division by a number near zero.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        Start pose ``[x, y, theta]`` [m, m, rad].
    v : float or array_like
        Linear velocity [m/s], broadcast against ``pose[..., 0]``.
    omega : float or array_like
        Angular velocity [rad/s], broadcast against ``pose[..., 0]``.
    dt : float or array_like
        Duration [s], >= 0.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        Pose after ``dt`` [m, m, rad], heading wrapped to (-pi, pi].

    Raises
    ------
    ValueError
        If ``dt`` < 0, ``pose`` is not of shape (..., 3), or an input holds NaN or
        inf.
    """
    pose = as_finite_array('pose', pose, last_dim=3)
    v = as_finite_array('v', v)
    omega = as_finite_array('omega', omega)
    dt = as_finite_array('dt', dt)
    if np.any(dt < 0.0):
        raise ValueError(f'dt must be >= 0, got {dt.tolist()!r}')
    return _arc(pose, v * dt, omega * dt)


def integrate_arcs(pose, arcs):
    """Integrate the unicycle exactly over a few constant twists in turn, in plain floats.

    The scalar counterpart of :func:`integrate_unicycle` applied arc after arc, for the short
    lists of the control path (numpy costs about 0.1 ms a call there): the same arc factors,
    with the same series below ``_SERIES_THRESHOLD``.

    Parameters
    ----------
    pose : array_like, shape (3,)
        Start pose [m, m, rad].
    arcs : iterable of (v, omega, dt)
        Twists [m/s, rad/s] held for ``dt`` [s] >= 0 each, in turn.

    Returns
    -------
    numpy.ndarray, shape (3,)
        The pose at the end, heading wrapped to (-pi, pi].
    """
    x, y, th = (float(p) for p in np.asarray(pose, float).reshape(3))
    for v, w, dt in arcs:
        if not (math.isfinite(v) and math.isfinite(w) and math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f'arc (v, omega, dt) = {(v, w, dt)} must be finite with dt >= 0')
        phi, ds = w * dt, v * dt
        if abs(phi) < _SERIES_THRESHOLD:
            p2 = phi * phi
            s_fac = 1.0 - p2 / 6.0 + p2 * p2 / 120.0
            c_fac = phi * (0.5 - p2 / 24.0 + p2 * p2 / 720.0)
        else:
            s_fac = math.sin(phi) / phi
            c_fac = 2.0 * math.sin(0.5 * phi) ** 2 / phi
        c, s = math.cos(th), math.sin(th)
        x += ds * (c * s_fac - s * c_fac)
        y += ds * (s * s_fac + c * c_fac)
        th += phi
    return np.array([x, y, float(wrap_angle(th))])


def integrate_diff_drive(pose, d_left, d_right, wheel_separation):
    """Update odometry from the distances travelled by the two wheels (exact arc).

    Assumes each wheel turned at a constant speed over the interval, so the axle
    midpoint followed a circular arc of length ``(d_left + d_right)/2`` turning by
    ``(d_right - d_left)/L``; see :func:`integrate_unicycle`.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        Pose ``[x, y, theta]`` before the motion [m, m, rad].
    d_left : float or array_like
        Distance travelled by the left wheel's contact point [m] (negative backwards).
    d_right : float or array_like
        Distance travelled by the right wheel's contact point [m].
    wheel_separation : float
        Distance between the wheels ``L`` [m], > 0.

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        Pose after the motion [m, m, rad], heading wrapped to (-pi, pi].

    Raises
    ------
    ValueError
        If ``wheel_separation`` is not > 0, ``pose`` is not of shape (..., 3), or an
        input holds NaN or inf.
    """
    pose = as_finite_array('pose', pose, last_dim=3)
    d_left = as_finite_array('d_left', d_left)
    d_right = as_finite_array('d_right', d_right)
    sep = _positive('wheel_separation', wheel_separation)
    return _arc(pose, 0.5 * (d_left + d_right), (d_right - d_left) / sep)


def counts_per_radian(encoder_lines, gear_ratio):
    """Return the encoder counts per radian of wheel rotation (4 counts per line).

    Parameters
    ----------
    encoder_lines : int
        Encoder lines per motor turn.
    gear_ratio : float
        Motor turns per wheel turn.
    """
    return 4 * encoder_lines * gear_ratio / (2.0 * math.pi)


def counts_per_metre(encoder_lines, gear_ratio, wheel_radius):
    """Return the encoder counts per metre of wheel travel (counts per radian / radius)."""
    return counts_per_radian(encoder_lines, gear_ratio) / wheel_radius

