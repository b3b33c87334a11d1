"""ROS parameters of the controller node, declared from the core's config schema.

Every field of :class:`~rmpc_controller.core.config.ControllerConfig` becomes a parameter of
the same name with a descriptor (description, range, read-only flag); the node's own
parameters are in :data:`NODE_PARAMS`.  Values are validated by the core's schema, so a
bad value is refused with the same message (name, value, allowed range) at start-up and at
run time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from rmpc_controller.core.config import (
    ConfigError,
    ControllerConfig,
    Spec,
    controller_docs,
    controller_schema,
)


@dataclass(frozen=True)
class NodeParams:
    """The node's own parameters (not part of the control law), validated."""

    xy_goal_tolerance: float = 0.05
    yaw_goal_tolerance: float = 0.05
    odom_timeout: float = 0.5
    use_stamped_cmd_vel: bool = False
    base_frame_id: str = 'base_link'
    odom_frame_id: str = 'odom'
    qos_depth: int = 10
    debug_topics: bool = True


NODE_PARAMS: dict[str, tuple[Any, Spec | None, str]] = {
    'xy_goal_tolerance': (0.05, Spec(lo=0.0, hi=10.0, lo_open=True),
                          'goal reached when the position error is below this [m]'),
    'yaw_goal_tolerance': (0.05, Spec(lo=0.0, hi=3.2, lo_open=True),
                           'goal reached when the heading error is below this [rad]'),
    'odom_timeout': (0.5, Spec(lo=0.0, hi=60.0, lo_open=True),
                     'odometry older than this stops the robot [s]'),
    'use_stamped_cmd_vel': (False, None, 'publish geometry_msgs/TwistStamped on cmd_vel'),
    'base_frame_id': ('base_link', None, 'frame_id of a stamped cmd_vel'),
    'odom_frame_id': ('odom', None, 'frame of the odometry; goals must be in this frame'),
    'qos_depth': (10, Spec(lo=1, hi=1000, integer=True), 'history depth of all topics'),
    'debug_topics': (True, None, 'publish ~/predicted_path and ~/debug (each built only '
                     'while it has a subscriber)'),
}
READ_ONLY = {'qos_depth', 'use_stamped_cmd_vel', 'debug_topics', 'period'}


def descriptor(name: str, spec: Spec | None, doc: str) -> ParameterDescriptor:
    """ParameterDescriptor with the range of ``spec`` (ranges in ROS are closed)."""
    d = ParameterDescriptor(name=name, read_only=name in READ_ONLY)
    if spec is None:
        d.description = doc
        return d
    d.description = f'{doc}; allowed: {spec.describe()}'
    if spec.choices is not None:
        d.additional_constraints = 'one of ' + ', '.join(spec.choices)
    elif spec.integer:
        d.integer_range = [IntegerRange(from_value=int(spec.lo if spec.lo is not None else -2**31),
                                        to_value=int(spec.hi if spec.hi is not None else 2**31),
                                        step=0)]
    elif spec.lo is not None and spec.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo),
                                                     to_value=float(spec.hi), step=0.0)]
    return d


def declare_all(node) -> None:
    """Declare every controller and node parameter on ``node`` with its descriptor.

    An override that rclpy refuses (out of the descriptor's range, wrong type) raises
    :class:`ConfigError` with the same message as the core's validation.
    """
    docs = controller_docs()
    items = [(name, default, spec, docs[name])
             for name, (default, spec) in controller_schema().items()]
    items += [(name, default, spec, doc) for name, (default, spec, doc) in NODE_PARAMS.items()]
    for name, default, spec, doc in items:
        try:
            node.declare_parameter(name, default, descriptor(name, spec, doc))
        except (InvalidParameterTypeException, InvalidParameterValueException) as e:
            override = getattr(node, '_parameter_overrides', {}).get(name)
            value = override.value if override is not None else None
            if spec is not None:
                spec.check(name, value)   # raises ConfigError naming the range
            raise ConfigError(f'{name} (={value!r}) must be of the type of {default!r}: '
                              f'{e}') from None


def validate_node_value(name: str, value: Any) -> Any:
    """Check one node parameter; raise ConfigError naming it and its range."""
    default, spec, _ = NODE_PARAMS[name]
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'{name} (={value!r}) must be true or false')
        return value
    if isinstance(default, str):
        if not isinstance(value, str) or not value:
            raise ConfigError(f'{name} (={value!r}) must be a non-empty string')
        return value
    return spec.check(name, value)


def build(values: dict[str, Any]) -> tuple[ControllerConfig, NodeParams]:
    """Return the validated configs from a name -> value mapping of all parameters."""
    schema = controller_schema()
    ctrl = ControllerConfig.from_dict({k: v for k, v in values.items() if k in schema})
    node = NodeParams(**{k: validate_node_value(k, v) for k, v in values.items()
                         if k in NODE_PARAMS})
    return ctrl, node

