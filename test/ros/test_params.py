"""ROS parameter descriptors from the schemas (ros.params): one rule for every node."""

from dataclasses import dataclass
import math
import os
from typing import ClassVar

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from rmpc_controller.core.config import controller_schema  # noqa: E402
from rmpc_controller.core.schema import Config, ConfigError, Param, param  # noqa: E402
from rmpc_controller.drive.config import BRIDGE_SCHEMA  # noqa: E402
from rmpc_controller.ros.params import NODE_PARAMS, declare_parameters, descriptor  # noqa: E402
from rmpc_controller.ros.recorder_node import RecorderConfig  # noqa: E402
from rmpc_controller.ros.unicycle_sim_node import UnicycleSim, UnicycleSimConfig  # noqa: E402
from rmpc_controller.sim.config import DriveSimConfig  # noqa: E402

ALL_SCHEMAS = {'rmpc_node': {**controller_schema(), **NODE_PARAMS},
               'rmpc_can_bridge': BRIDGE_SCHEMA, 'rmpc_drive_sim': DriveSimConfig.schema(),
               'rmpc_record': RecorderConfig.schema(),
               'rmpc_unicycle_sim': UnicycleSimConfig.schema()}


def test_integer_ranges_have_step_1_float_ranges_step_0():
    d = descriptor('n', Param(5, 'horizon', lo=1, hi=100))
    r = d.integer_range[0]
    assert (r.from_value, r.to_value, r.step) == (1, 100, 1)
    assert not d.floating_point_range and d.description == 'horizon'
    assert d.additional_constraints == 'an integer in [1, 100]'
    r = descriptor('n', Param(5, '', lo=0, hi=9, lo_open=True)).integer_range[0]
    assert (r.from_value, r.to_value, r.step) == (1, 9, 1)     # (0, 9] of the integers
    f = descriptor('x', Param(0.5, '', lo=0.0, hi=2.0)).floating_point_range[0]
    assert (f.from_value, f.to_value, f.step) == (0.0, 2.0, 0.0)


def test_evenly_spaced_integer_choices_become_a_stepped_range():
    r = descriptor('s', Param(1, '', choices=(-1, 1))).integer_range[0]
    assert (r.from_value, r.to_value, r.step) == (-1, 1, 2)
    assert not descriptor('s', Param(1, '', choices=(1, 2, 4))).integer_range
    d = descriptor('m', Param('a', '', choices=('a', 'b')), read_only=True)
    assert d.read_only and d.additional_constraints == "one of 'a', 'b'"


@pytest.mark.parametrize('p', [Param(0.5, '', lo=0.0), Param(3, '', hi=9), Param('a', ''),
                               Param(True, ''), Param((1.0,), '', lo=0.0, hi=1.0)])
def test_no_ros_range_without_both_bounds_of_a_scalar_number(p):
    d = descriptor('p', p)
    assert not d.integer_range and not d.floating_point_range


@pytest.mark.parametrize('node', ALL_SCHEMAS)
def test_every_nodes_ranges_follow_the_rule(node):
    for name, p in ALL_SCHEMAS[node].items():
        d = descriptor(name, p)
        for r in d.integer_range:
            assert r.step == (2 if p.choices == (-1, 1) else 1), name
        for r in d.floating_point_range:
            assert r.step == 0.0 and (r.from_value, r.to_value) == (p.lo, p.hi), name


@dataclass(frozen=True)
class _Cfg(Config):
    count: int = param(3, 'count', lo=1, hi=10)
    sign: int = param(1, 'sign', choices=(-1, 1))
    gain: float = param(0.5, 'gain', lo=0.0, hi=1.0, lo_open=True)
    scale: float = param(1.0, 'scale', lo=0.0, lo_open=True)
    start: tuple[float, ...] = param((0.0, 0.0), 'start', length=2)
    mode: str = param('a', 'mode', choices=('a', 'b'))
    frame: str = param('odom', 'frame', nonempty=True)

    KIND: ClassVar[str] = 'test'


@pytest.fixture
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def _node(ctx, **overrides):
    node = Node('params_test', context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    try:
        return node, declare_parameters(node, _Cfg.schema(), read_only={'frame'})
    except Exception:
        node.destroy_node()
        raise


def test_declared_values_are_checked_and_converted(ctx):
    node, values = _node(ctx, count=10, sign=-1, start=[1.0, 2.0])
    try:
        assert values == {'count': 10, 'sign': -1, 'gain': 0.5, 'scale': 1.0,
                          'start': (1.0, 2.0), 'mode': 'a', 'frame': 'odom'}
        assert _Cfg.from_dict(values).start == (1.0, 2.0)
        assert node.describe_parameter('frame').read_only
        assert not node.describe_parameter('count').read_only
    finally:
        node.destroy_node()


@pytest.mark.parametrize('overrides, match', [
    ({'count': 11}, r'^count \(=11\) must be an integer in \[1, 10\]$'),    # rclpy range
    ({'count': 0}, r'^count \(=0\) must be an integer in \[1, 10\]$'),
    ({'sign': 0}, r'^sign \(=0\) must be one of -1, 1$'),                   # step 2
    ({'gain': 0.0}, r'^gain \(=0.0\) must be a finite number in \(0, 1\]$'),  # open bound
    ({'scale': -1.0}, r'^scale \(=-1.0\) must be a finite number in \(0, inf\]$'),
    ({'start': [1.0]}, r'^start \(=.*\) must be a list of 2 finite numbers$'),
    ({'mode': 'c'}, r"^mode \(='c'\) must be one of 'a', 'b'$"),
    ({'frame': ''}, r"^frame \(=''\) must be a non-empty string$"),
    ({'count': 2.5}, r'^count \(=2.5\) must be an integer in \[1, 10\]$'),  # wrong ROS type
    ({'gain': 1}, r'^gain \(=1\) must be of the type of 0.5'),
])
def test_start_up_rejection_uses_the_schemas_message(ctx, overrides, match):
    with pytest.raises(ConfigError, match=match):
        _node(ctx, **overrides)


def test_run_time_set_is_held_to_the_ros_ranges(ctx):
    node, _ = _node(ctx)
    try:
        results = node.set_parameters([
            Parameter('count', value=11), Parameter('count', value=1), Parameter('sign', value=0),
            Parameter('sign', value=-1), Parameter('gain', value=2.0),
            Parameter('gain', value=math.nan), Parameter('frame', value='map')])
        assert [r.successful for r in results] == [False, True, False, True, False, False,
                                                   False]
        assert 'read-only' in results[-1].reason
    finally:
        node.destroy_node()


def test_unicycle_sim_declares_from_its_schema(ctx):
    sim = UnicycleSim(context=ctx, parameter_overrides=[Parameter('rate', value=0.0),
                                                        Parameter('start', value=[1.0, 2.0, 0.5])])
    try:
        assert list(sim.pose) == [1.0, 2.0, 0.5]
        assert not sim.set_parameters([Parameter('v_max', value=-1.0)])[0].successful
        assert sim.set_parameters([Parameter('v_max', value=0.3)])[0].successful
        assert not sim.set_parameters([Parameter('rate', value=10.0)])[0].successful
    finally:
        sim.destroy_node()
    with pytest.raises(ConfigError, match=r'start \(=.*\) must be a list of 3 finite numbers'):
        UnicycleSim(context=ctx, parameter_overrides=[Parameter('start', value=[1.0, 2.0])])
    with pytest.raises(ConfigError, match=r'rate \(=2000.0\) must be a finite number in \[0'):
        UnicycleSim(context=ctx, parameter_overrides=[Parameter('rate', value=2000.0)])
