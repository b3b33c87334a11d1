"""ROS parameters from the schemas: one descriptor rule for every node, and rmpc_node's own.

:func:`declare_parameters` declares the parameters of a schema (name ->
:class:`~rmpc_controller.core.schema.Param`) on a node, each with the descriptor of
:func:`descriptor`; every node (``rmpc_node``, ``rmpc_can_bridge``, ``rmpc_drive_sim``,
``rmpc_record``, ``rmpc_unicycle_sim``) declares its parameters this way.  A value that the
schema refuses raises :class:`~rmpc_controller.core.schema.ConfigError` with the schema's
message (name, value, allowed range), at start-up whether rclpy or the schema catches it.

Descriptor rule (ROS ranges are closed and need both bounds):

- ``description`` is the meaning; ``additional_constraints`` the schema's allowed values;
- a number with both bounds gets a range: ``FloatingPointRange(lo, hi, step=0.0)`` (step 0:
  any value in between) or ``IntegerRange(lo, hi, step=1)`` (every integer in between; an
  open lower bound ``(lo`` becomes ``lo + 1``).  rclpy and rcl_interfaces treat an integer
  step of 0 as "no step constraint", which for integers is the same set; ``step=1`` says
  it explicitly, as rclcpp code and ``ros2 param describe`` ("Step: 1") do;
- integer choices evenly spaced (e.g. ``(-1, 1)``) become an ``IntegerRange`` whose step is
  their spacing (``-1..1`` step 2: only -1 and 1); other choices, half-bounded numbers,
  open bounds, list lengths and non-empty strings are checked by the schema only (at
  start-up, and by the node's ``on_set_parameters`` callback where it has one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Collection, Mapping, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from rmpc_controller.core.config import ControllerConfig, controller_schema
from rmpc_controller.core.schema import (
    Config,
    ConfigError,
    Param,
    autostart_param,
    param,
    schema_of,
    tf_frame_prefix_enable_param,
    tf_frame_prefix_param,
)
from rmpc_controller.ros.names import unknown_params, warn_unused_params_files


def descriptor(name: str, p: Param, *, read_only: bool = False) -> ParameterDescriptor:
    """Return the ParameterDescriptor of parameter ``name`` (rule: module docstring)."""
    d = ParameterDescriptor(name=name, description=p.doc, read_only=read_only)
    if p.kind is not bool:
        d.additional_constraints = p.describe()
    if p.kind is int and p.choices is not None:
        values = sorted(p.choices)
        steps = {b - a for a, b in zip(values, values[1:])}
        if len(steps) <= 1:
            d.integer_range = [IntegerRange(from_value=values[0], to_value=values[-1],
                                            step=steps.pop() if steps else 1)]
    elif p.kind is int and p.lo is not None and p.hi is not None:
        lo = int(p.lo) + 1 if p.lo_open else int(p.lo)
        d.integer_range = [IntegerRange(from_value=lo, to_value=int(p.hi), step=1)]
    elif p.kind is float and p.lo is not None and p.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                     to_value=float(p.hi), step=0.0)]
    return d


def declare_parameters(node, schema: Mapping[str, Param], *,
                       read_only: bool | Collection[str] = (),
                       cli_args: Sequence[str] | None = None) -> dict[str, Any]:
    """Declare every parameter of ``schema`` on ``node``; return name -> checked value.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (its parameter overrides give the values).
    schema : mapping of str to Param
        The parameters, e.g. ``BridgeConfig.schema()``.
    read_only : bool or collection of str
        ``True``: all read-only; else the names of the read-only ones.
    cli_args : sequence of str, optional
        The node's own command-line arguments: with the process's, their ``--params-file``
        files are checked to give the node at least one parameter (else a warning names the
        file and the node, :func:`~rmpc_controller.ros.names.warn_unused_params_files`) and
        no key it does not declare (:func:`reject_unknown_params`).

    Raises
    ------
    ConfigError
        A value outside the schema (the schema's message) or of the wrong ROS type; a key of
        a parameter file that the node does not declare.
    """
    values = {}
    for name, p in schema.items():
        ro = read_only if isinstance(read_only, bool) else name in read_only
        default = list(p.default) if isinstance(p.default, tuple) else p.default
        try:
            node.declare_parameter(name, default, descriptor(name, p, read_only=ro))
        except (InvalidParameterTypeException, InvalidParameterValueException) as e:
            override = getattr(node, '_parameter_overrides', {}).get(name)
            value = override.value if override is not None else None
            p.check(name, value)   # raises ConfigError naming the range
            raise ConfigError(f'{name} (={value!r}) must be of the type of {default!r}: '
                              f'{e}') from None
        values[name] = p.check(name, node.get_parameter(name).value)
    warn_unused_params_files(node, schema, cli_args)
    reject_unknown_params(node, schema, cli_args)
    return values


def all_parameter_names() -> set[str]:
    """Return the parameter names of every node of the package (for wildcard sections)."""
    from rmpc_controller.drive.config import BRIDGE_SCHEMA
    from rmpc_controller.io.record_config import RecorderConfig
    from rmpc_controller.sim.config import DriveSimConfig, UnicycleSimConfig
    return {*controller_schema(), *NODE_PARAMS, *BRIDGE_SCHEMA, *DriveSimConfig.schema(),
            *RecorderConfig.schema(), *UnicycleSimConfig.schema()}


def reject_unknown_params(node, declared, cli_args: Sequence[str] | None = None) -> None:
    """Raise ConfigError for a parameter-file key the node does not declare (a typo).

    ROS itself drops such a key silently (the node would run with the default); here it
    stops the start-up with the file, the section, the key and the nearest valid name
    (:func:`~rmpc_controller.ros.names.unknown_params`). The files are the process's
    ``--params-file`` arguments and the node's own ``cli_args``.
    """
    import sys
    argv = [*sys.argv, *(cli_args or ())]
    bad = unknown_params(argv, node.get_fully_qualified_name(), declared,
                         all_parameter_names())
    if bad:
        raise ConfigError('; '.join(bad))


# -- rmpc_node ------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeParams(Config):
    """The controller node's own parameters (not part of the control law), validated."""

    xy_goal_tolerance: float = param(0.05, 'goal reached when the position error is below '
                                     'this [m]', lo=0.0, hi=10.0, lo_open=True)
    yaw_goal_tolerance: float = param(0.05, 'goal reached when the heading error is below '
                                      'this [rad]', lo=0.0, hi=3.2, lo_open=True)
    trans_stopped_velocity: float = param(0.05, '... and the odometry speed |v| is below '
                                          'this [m/s] (as the StoppedGoalChecker of Nav2)',
                                          lo=0.0, hi=10.0, lo_open=True)
    rot_stopped_velocity: float = param(0.1, '... and the odometry turn rate |omega| is below '
                                        'this [rad/s]', lo=0.0, hi=10.0, lo_open=True)
    odom_timeout: float = param(0.5, 'odometry older than this stops the robot [s]',
                                lo=0.0, hi=60.0, lo_open=True)
    stall_timeout: float = param(3.0, 'wheels not following: the robot commanded to move '
                                 '(|v| or |omega| above the stopped velocities) but the '
                                 'odometry stopped for this long aborts the goal and stops '
                                 'the robot [s]; 0: never', lo=0.0, hi=600.0)
    latency_compensation: bool = param(True, 'start the MPC from the pose predicted for the '
                                       'moment its command reaches the wheels: from the '
                                       "odometry's stamp over the tick's own time and "
                                       'input_delay, under the commands already sent')
    input_delay: float = param(0.0, 'time from publishing cmd_vel to the wheels following it '
                               "(the bus cycle, the drive's response) [s]", lo=0.0, hi=1.0)
    thread_priority: int = param(0, 'SCHED_FIFO priority of the node (its MPC tick); 0: the '
                                 'normal scheduler', lo=0, hi=99)
    use_stamped_cmd_vel: bool = param(False, 'publish geometry_msgs/TwistStamped on cmd_vel')
    base_frame_id: str = param('base_link', 'frame_id of a stamped cmd_vel', nonempty=True)
    odom_frame_id: str = param('odom', 'frame of the odometry; goals must be in this frame',
                               nonempty=True)
    tf_frame_prefix_enable: bool = tf_frame_prefix_enable_param()
    tf_frame_prefix: str = tf_frame_prefix_param()
    autostart: bool = autostart_param()
    qos_depth: int = param(10, 'history depth of all topics', lo=1, hi=1000)
    debug_topics: bool = param(True, 'publish ~/predicted_path and ~/debug (each built only '
                               'while it has a subscriber)')

    KIND: ClassVar[str] = 'node'


NODE_PARAMS: dict[str, Param] = schema_of(NodeParams)
READ_ONLY = frozenset({'qos_depth', 'use_stamped_cmd_vel', 'debug_topics', 'period',
                       'thread_priority', 'tf_frame_prefix_enable', 'tf_frame_prefix',
                       'autostart'})


def declare_all(node, cli_args: Sequence[str] | None = None) -> None:
    """Declare every controller and node parameter on ``node`` (:func:`declare_parameters`)."""
    declare_parameters(node, {**controller_schema(), **NODE_PARAMS}, read_only=READ_ONLY,
                       cli_args=cli_args)


def build(values: Mapping[str, Any]) -> tuple[ControllerConfig, NodeParams]:
    """Return the validated configs from a name -> value mapping of all parameters."""
    schema = controller_schema()
    ctrl = ControllerConfig.from_dict({k: v for k, v in values.items() if k in schema})
    node = NodeParams.from_dict({k: v for k, v in values.items() if k in NODE_PARAMS})
    return ctrl, node
