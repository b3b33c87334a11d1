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
    unknown_params,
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


def _file(tmp_path, data, name='p.yaml'):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return ['--ros-args', '--params-file', str(path)]


def test_a_misspelt_key_is_named_with_the_nearest_valid_name(tmp_path):
    from rmpc_controller.core.config import controller_schema
    argv = _file(tmp_path, {'/**/rmpc_node': {'ros__parameters': {'q_xi_2': 1.0, 'n1': 15}}})
    (msg,) = unknown_params(argv, '/rob1/rmpc_node', controller_schema())
    assert "section '/**/rmpc_node': 'q_xi_2' is not a parameter of /rob1/rmpc_node; " \
           "did you mean 'q_xi2'?" in msg and 'p.yaml' in msg


def test_a_renamed_parameter_names_its_new_name(tmp_path):
    from rmpc_controller.core.config import controller_schema
    argv = _file(tmp_path, {'/**/rmpc_node': {'ros__parameters': {'u1_max': 0.5}}})
    (msg,) = unknown_params(argv, '/rmpc_node', controller_schema())
    assert msg.endswith("'u1_max' is not a parameter of /rmpc_node; it was renamed "
                        "'omega_max'"), msg


def test_wildcard_sections_refuse_only_what_no_node_has(tmp_path):
    from rmpc_controller.core.config import controller_schema
    from rmpc_controller.ros.params import all_parameter_names
    every = all_parameter_names()
    assert {'can_channel', 'q_xi2', 'output', 'road_seed'} <= every
    argv = _file(tmp_path, {'/**': {'ros__parameters': {
        'use_sim_time': True, 'can_channel': 'can1', 'qos_overrides': {'/odom': {
            'subscription': {'reliability': 'best_effort'}}}, 'v_mx': 0.4}}})
    (msg,) = unknown_params(argv, '/rmpc_node', controller_schema(), every)
    assert "'v_mx' is not a parameter of /rmpc_node; did you mean 'v_max'?" in msg
    # a section of another node, or of this node under another namespace, is not this node's
    argv = _file(tmp_path, {'/**/nonexistent': {'ros__parameters': {'bogus': 1}},
                            '/rob2/rmpc_node': {'ros__parameters': {'bogus': 1}}}, 'q.yaml')
    assert unknown_params(argv, '/rob1/rmpc_node', controller_schema(), every) == []


def test_a_file_that_is_not_yaml_is_named(tmp_path):
    argv = _file(tmp_path, '/**/rmpc_node: {ros__parameters: [unclosed\n')
    (msg,) = unknown_params(argv, '/rmpc_node', set())
    assert msg.startswith(f'parameter file {tmp_path / "p.yaml"}: cannot be read as YAML')


def test_the_shipped_robot_files_hold_only_declared_keys():
    from rmpc_controller.core.config import controller_schema
    from rmpc_controller.drive.config import BRIDGE_SCHEMA
    from rmpc_controller.ros.params import NODE_PARAMS, all_parameter_names
    from rmpc_controller.ros.recorder_node import RecorderConfig
    from rmpc_controller.tools import scenarios as scen
    schemas = {'rmpc_node': {**controller_schema(), **NODE_PARAMS},
               'rmpc_can_bridge': BRIDGE_SCHEMA, 'rmpc_record': RecorderConfig.schema()}
    for robot in ('rob1', 'rob2'):
        argv = ['--ros-args', '--params-file', str(scen.config_dir() / f'{robot}.yaml')]
        for node, schema in schemas.items():
            for ns in ('', f'/{robot}'):
                assert unknown_params(argv, f'{ns}/{node}', schema,
                                      all_parameter_names()) == [], (robot, node)
