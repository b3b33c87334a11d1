"""Names under a namespace: frame prefixes, per-robot hardware ids, parameter-file sections.

The section rule (``ros/names.section_matches``) is held against rcl itself: for each key and
namespace a parameter file is given to a real rclpy node, and whether rcl applied the
section must be what the rule says.
"""

import uuid

import pytest
import rclpy
import yaml

from rmpc_controller.ros.names import (
    frame_prefix,
    hardware_id,
    params_files,
    section_matches,
    unused_params_files,
)


@pytest.mark.parametrize('enable, prefix, namespace, want', [
    (True, '', '/rob1', 'rob1/'), (True, '', '/', ''), (True, '', '', ''),
    (True, 'x', '/rob1', 'x/'), (True, '/x/', '/rob1', 'x/'), (True, '', '/a/b', 'a/b/'),
    (False, 'x', '/rob1', '')])
def test_frame_prefix_has_diff_drive_controllers_meaning(enable, prefix, namespace, want):
    assert frame_prefix(enable, prefix, namespace) == want


def test_hardware_id_is_per_robot():
    assert hardware_id('/rob1/rmpc_can_bridge', 'can:socketcan:can0') == \
        'rob1/can:socketcan:can0'
    assert hardware_id('/rmpc_can_bridge', 'can:socketcan:can0') == 'can:socketcan:can0'


def test_params_files_are_read_from_the_ros_args_only():
    argv = ['prog', '--params-file', 'no.yaml', '--ros-args', '--params-file', 'a.yaml',
            '-p', 'x:=1', '--', '--params-file', 'no2.yaml', '--ros-args', '--params-file',
            'b.yaml']
    assert params_files(argv) == ['a.yaml', 'b.yaml']


KEYS = ['/**', '/**/rmpc_node', 'rmpc_node', '/rmpc_node', '/rob1/rmpc_node', '/*/rmpc_node',
        '/rob2/rmpc_node', '/**/other']


@pytest.mark.parametrize('namespace', ['/', '/rob1', '/a/rob1'])
@pytest.mark.parametrize('key', KEYS)
def test_section_rule_is_rcls(tmp_path, key, namespace):
    path = tmp_path / 'p.yaml'
    path.write_text(yaml.safe_dump({key: {'ros__parameters': {'probe': 7}}}))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('rmpc_node', namespace=namespace, context=ctx,
                                 cli_args=['--ros-args', '--params-file', str(path)])
        applied = node.declare_parameter('probe', 0).value == 7   # what rcl gave the node
        fqn = node.get_fully_qualified_name()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert section_matches(key, fqn) == applied, (key, fqn, applied)
    unused = unused_params_files(['--ros-args', '--params-file', str(path)], fqn, {'probe'})
    assert (unused == []) == applied


def test_a_file_giving_only_rclpys_own_parameters_counts_as_used(tmp_path):
    path = tmp_path / f'{uuid.uuid4().hex}.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'use_sim_time': True}}}))
    assert unused_params_files(['--ros-args', '--params-file', str(path)], '/rob1/rmpc_node',
                               {'v_max'}) == []
