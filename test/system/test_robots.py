"""Two complete robots in one DDS domain, each in its namespace, and the robot files under any.

``rmpc_demo --robots 2`` (threads of one process here) runs rob1 and rob2, each with its own
robot file, CAN bus, frames and goal; both reach their goals, and the ROS graph shows that no
node of one robot publishes or subscribes a topic of the other (only ``/tf`` and
``/diagnostics`` are shared). The nodes started as processes with ``-r __ns:=/robN`` and the
shipped robot file get exactly the file's parameters (read back over their parameter
services); a file whose sections do not match the node makes it warn with the file's and
the node's names.
"""

from pathlib import Path
import time

import pytest
from rcl_interfaces.srv import GetParameters, ListParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import parameter_value_to_python
import yaml

from rmpc_controller.io.bagio import open_any
from rmpc_controller.tools import demo
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools.stack.launch import NodeProcess, random_domain_id

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.alone
def test_two_robots_reach_their_own_goals_and_never_touch_each_others_topics(
        tmp_path, relaxed_heartbeats):
    result = demo.run_robots(2, 'fig7', start=(1.0, 0.5, 0.3), goal=(0.2, -0.1, 0.1),
                             duration=30.0, out=tmp_path, progress=False, hold_time=0.5)
    assert set(result['robots']) == {'rob1', 'rob2'}
    starts = [tuple(s['start']) for s in result['robots'].values()]
    assert starts[0] != starts[1]
    for name, s in result['robots'].items():
        ns = f'/{name}'
        assert s['namespace'] == ns and s['robot'] == name
        assert s['status'] == 'goal reached and held', (name, s['status'])
        assert s['final_position_error_m'] <= 0.1 and s['final_heading_error_rad'] <= 0.1
        assert s['faults']['bridge'] == []
        iso = result['isolation'][ns]
        assert {'rmpc_node', 'rmpc_can_bridge', 'rmpc_drive_sim', 'rmpc_record'} <= \
            set(iso['nodes'])
        assert iso['foreign_topics'] == [], (ns, iso)
        # the robot's bag: its own topics and the shared ones, its frames prefixed
        reader = open_any(Path(s['bag']))
        try:
            topics = {c.topic for c in reader.connections}
            assert {f'{ns}/odom', f'{ns}/cmd_vel', f'{ns}/goal_pose', f'{ns}/rmpc_node/debug',
                    '/tf'} <= topics
            assert all(t.startswith(ns + '/') or t in demo.SHARED_TOPICS for t in topics)
            frames = set()
            for conn, _, raw in reader.messages():
                if conn.topic == f'{ns}/odom':
                    msg = reader.deserialize(raw, conn.msgtype)
                    frames.add((msg.header.frame_id, msg.child_frame_id))
        finally:
            reader.close()
        assert frames == {(f'{name}/odom', f'{name}/base_link')}


def _parameters(node, fqn: str) -> dict:
    """Every parameter of the node ``fqn``, read over its parameter services."""
    def call(srv, name, req):
        cli = node.create_client(srv, f'{fqn}/{name}')
        assert cli.wait_for_service(timeout_sec=30.0), f'{fqn}/{name}'
        fut = cli.call_async(req)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        executor.spin_until_future_complete(fut, timeout_sec=10.0)
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_client(cli)
        return fut.result()
    names = call(ListParameters, 'list_parameters', ListParameters.Request()).result.names
    values = call(GetParameters, 'get_parameters', GetParameters.Request(names=names)).values
    return {n: parameter_value_to_python(v) for n, v in zip(names, values)}


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= 1e-12 * max(1.0, abs(float(a)))
    return a == b


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.parametrize('robot', ['rob1', 'rob2'])
def test_nodes_under_a_namespace_get_the_robot_files_parameters(tmp_path, robot):
    """As ``ros2 run rmpc_controller <node> --ros-args -r __ns:=/robN --params-file ...``."""
    domain = random_domain_id()
    path = REPO / 'config' / f'{robot}.yaml'
    sections = scen.robot_params(robot)
    # autostart false: the nodes declare their parameters without opening a bus or
    # compiling a solver (the parameters are what is read back here)
    procs = {name: NodeProcess(name, [path], tmp_path / f'{name}.log', domain,
                               overrides={'autostart': False} if name != 'rmpc_record' else
                               {'output': str(tmp_path / 'bag')},
                               remaps={'__ns': f'/{robot}'})
             for name in ('rmpc_node', 'rmpc_can_bridge', 'rmpc_record')}
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('reader', context=ctx)
    try:
        for name, proc in procs.items():
            got = _parameters(node, f'/{robot}/{name}')
            want = dict(sections[name])
            if name != 'rmpc_record':
                want['autostart'] = False
            else:
                want['output'] = str(tmp_path / 'bag')
            wrong = {k: (v, got.get(k)) for k, v in want.items() if not _same(v, got.get(k))}
            assert not wrong, f'{name}: file vs node: {wrong}\n{proc.output()[-2000:]}'
            assert 'none of its parameters' not in proc.output()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for proc in procs.values():
            proc.stop()


@pytest.mark.processes
def test_a_parameter_file_that_gives_the_node_nothing_is_named_in_a_warning(tmp_path):
    domain = random_domain_id()
    bare = tmp_path / 'bare.yaml'   # keyed by the bare node name: no match under /rob1
    bare.write_text(yaml.safe_dump({'rmpc_can_bridge': {'ros__parameters': {'v_max': 0.3}}}))
    proc = NodeProcess('rmpc_can_bridge', [bare], tmp_path / 'bridge.log', domain,
                       overrides={'autostart': False}, remaps={'__ns': '/rob1'})
    try:
        deadline = time.monotonic() + 30.0
        while 'none of its parameters' not in proc.output() and time.monotonic() < deadline:
            time.sleep(0.2)
        out = proc.output()
        assert f'parameter file {bare} gives /rob1/rmpc_can_bridge none of its parameters' \
            in out, out
        assert "'/**/rmpc_can_bridge:'" in out
    finally:
        proc.stop()
