"""Conversions between ROS messages and the plain data of core / drive (one module, functions).

Nothing here keeps state or talks to the network; nodes call these from their callbacks.
"""

from __future__ import annotations

import math
from typing import Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Quaternion, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rmpc_controller.core.chained import from_chained
from rmpc_controller.core.record import DEBUG_LABELS, RobotTick

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


def twist_to_vw(msg: Twist | TwistStamped) -> tuple[float, float]:
    """Return ``(v, omega)`` [m/s, rad/s] of a planar Twist or TwistStamped.

    Only ``linear.x`` and ``angular.z`` are used (a differential drive cannot follow the
    other components). The values are returned as given, NaN and inf included: the caller
    rejects and counts those.
    """
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(twist.linear.x), float(twist.angular.z)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Quaternion of a rotation by ``yaw`` [rad] about z."""
    q = Quaternion()
    q.z = math.sin(0.5 * yaw)
    q.w = math.cos(0.5 * yaw)
    return q


def pose_stamped_msg(stamp: Time, frame_id: str, pose: Sequence[float]) -> PoseStamped:
    """Return a PoseStamped of the planar pose (x, y, theta) [m, m, rad] in ``frame_id``."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.pose.position.x, msg.pose.position.y = float(pose[0]), float(pose[1])
    msg.pose.orientation = yaw_to_quaternion(float(pose[2]))
    return msg


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw [rad] of a quaternion (rotation about z; roll and pitch ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _diag6(values: Sequence[float]) -> list[float]:
    cov = [0.0] * 36
    for i, value in enumerate(values):
        cov[7 * i] = float(value)
    return cov


def odometry_msg(stamp: Time, frame_id: str, child_frame_id: str, pose: Sequence[float],
                 v: float, omega: float, pose_covariance_diagonal: Sequence[float],
                 twist_covariance_diagonal: Sequence[float]) -> Odometry:
    """Build nav_msgs/Odometry from a planar pose ``[x, y, theta]`` and twist ``(v, omega)``.

    The twist is in the child frame (REP 105: base_link), the pose in ``frame_id`` (odom);
    the covariances are diagonal, from the parameters (x, y, z, roll, pitch, yaw).
    """
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = float(pose[0])
    msg.pose.pose.position.y = float(pose[1])
    msg.pose.pose.orientation = yaw_to_quaternion(float(pose[2]))
    msg.pose.covariance = _diag6(pose_covariance_diagonal)
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(omega)
    msg.twist.covariance = _diag6(twist_covariance_diagonal)
    return msg


def joint_state_msg(stamp: Time, names: Sequence[str], positions: Sequence[float],
                    velocities: Sequence[float]) -> JointState:
    """Build sensor_msgs/JointState for the wheels (angles [rad], rates [rad/s])."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(p) for p in positions]
    msg.velocity = [float(v) for v in velocities]
    return msg


def _kv(key: str, value) -> KeyValue:
    return KeyValue(key=str(key), value=str(value))


def bridge_diagnostics(prefix: str, hardware_id: str, status: dict) -> list[DiagnosticStatus]:
    """DiagnosticStatus entries (bridge + one per drive) from ``DiffDriveBase.status()``."""
    out = []
    faults = status['faults']
    counters = status['counters']
    e_stop = status.get('e_stop', 'off')
    if faults:
        level, message = ERROR, 'FAULT: ' + '; '.join(faults)
    elif e_stop != 'off':
        level, message = WARN, f"EMERGENCY STOP {e_stop} ({status.get('e_stop_reason', '')})"
    elif not status['enabled']:
        level, message = WARN, 'drives not enabled'
    else:
        level, message = OK, 'enabled'
    bridge = DiagnosticStatus(level=level, name=f'{prefix}: bridge', message=message,
                              hardware_id=hardware_id)
    bridge.values = [_kv(k, v) for k, v in counters.items()]
    bridge.values += [_kv('enabled', status['enabled']),
                      _kv('want_enabled', status['want_enabled']),
                      _kv('e_stop', e_stop), _kv('lifecycle', status.get('lifecycle', '')),
                      _kv('target_left', status['targets'][0]),
                      _kv('target_right', status['targets'][1])]
    bridge.values += [_kv(f'sync_period_ms_{k}', f'{v:.3f}')
                      for k, v in status.get('sync_period_ms', {}).items()]
    bridge.values += [_kv(f'fault_{i}', f) for i, f in enumerate(faults)]
    out.append(bridge)
    for name, drive in status['drives'].items():
        state = drive['state']
        if state in ('FAULT', 'FAULT REACTION ACTIVE'):
            level = ERROR
        elif state == 'OPERATION ENABLED':
            level = OK
        else:
            level = WARN
        sw = drive['statusword']
        entry = DiagnosticStatus(level=level, name=f'{prefix}: {name} drive', message=state,
                                 hardware_id=f'{hardware_id}/node{drive["node_id"]}')
        entry.values = [_kv(k, v) for k, v in drive.items() if k != 'statusword']
        entry.values.append(_kv('statusword', 'none' if sw is None else f'0x{sw:04X}'))
        out.append(entry)
    return out


# ---------------------------------------------------------------- controller node
def pose_from_msg(pose) -> np.ndarray:
    """Planar ``[x, y, theta]`` of a geometry_msgs/Pose; ValueError if not finite/unit."""
    q = pose.orientation
    vals = [pose.position.x, pose.position.y, q.x, q.y, q.z, q.w]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f'pose contains non-finite values {vals}')
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f'orientation quaternion has norm {norm:.6f}, not 1')
    return np.array([float(pose.position.x), float(pose.position.y), quaternion_to_yaw(q)])


def check_odometry_fields(msg: Odometry, odom_frame: str, base_frame: str) -> None:
    """Raise ValueError when an odometry message's frames or covariances are out of range.

    ``header.frame_id`` must be empty or ``odom_frame``, ``child_frame_id`` empty or
    ``base_frame``; each covariance (6 x 6, row-major) finite, with a diagonal >= 0.
    """
    if msg.header.frame_id and msg.header.frame_id != odom_frame:
        raise ValueError(f"odometry frame '{msg.header.frame_id[:80]}' is not the odometry "
                         f"frame '{odom_frame}'")
    if msg.child_frame_id and msg.child_frame_id != base_frame:
        raise ValueError(f"odometry child frame '{msg.child_frame_id[:80]}' is not the base "
                         f"frame '{base_frame}' (base_frame_id)")
    for name, cov in (('pose', msg.pose.covariance), ('twist', msg.twist.covariance)):
        c = np.asarray(cov, float).reshape(6, 6)
        if not np.all(np.isfinite(c)):
            raise ValueError(f'odometry {name} covariance is not finite')
        if np.any(np.diag(c) < 0.0):
            raise ValueError(f'odometry {name} covariance has a negative variance '
                             f'{np.diag(c).round(6).tolist()}')


def key_values(values: dict) -> list[KeyValue]:
    """diagnostic_msgs/KeyValue list from a dict (values as strings)."""
    return [_kv(k, v) for k, v in values.items()]


def debug_array(tick: RobotTick) -> Float64MultiArray:
    """std_msgs/Float64MultiArray of one robot's tick, the columns of ``DEBUG_COLUMNS``.

    ``layout.dim[0].label`` holds the comma-separated labels (``DEBUG_LABELS``), so a bag is
    self-describing.
    """
    msg = Float64MultiArray()
    n = len(DEBUG_LABELS)
    msg.layout.dim = [MultiArrayDimension(label=','.join(DEBUG_LABELS), size=n, stride=n)]
    msg.data = tick.debug_row()
    return msg


def predicted_path(tick: RobotTick, goal, frame_id: str, stamp: Time, period: float) -> Path:
    """nav_msgs/Path of one robot's predicted poses k+1..k+N (odometry frame)."""
    theta = tick.pred_x1
    xi = tick.pred_xi
    n = min(theta.shape[0], xi.shape[0])
    local = from_chained(np.column_stack([theta[:n], xi[:n, 0], xi[:n, 1]]))
    c, s = math.cos(goal[2]), math.sin(goal[2])
    x = goal[0] + c * local[:, 0] - s * local[:, 1]
    y = goal[1] + s * local[:, 0] + c * local[:, 1]
    half = 0.5 * (goal[2] + local[:, 2])           # yaw_to_quaternion, vectorised
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    for xj, yj, qz, qw in zip(x.tolist(), y.tolist(), np.sin(half).tolist(),
                              np.cos(half).tolist()):
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = xj, yj
        ps.pose.orientation.z, ps.pose.orientation.w = qz, qw
        msg.poses.append(ps)
    return msg
