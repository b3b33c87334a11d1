"""rmpc_record (raw subscriptions -> crash-safe mcap) and rmpc_plot (mcap and sqlite3 bags)."""

import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
import uuid

from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from rmpc_controller.io import bagio
from rmpc_controller.ros.controller_node import DEBUG_FIELDS
from rmpc_controller.ros.conversions import yaw_to_quaternion
from rmpc_controller.ros.recorder_node import RecorderNode
from rmpc_controller.tools import plot


def _odom(t: float) -> Odometry:
    m = Odometry()
    m.header.frame_id = 'odom'
    m.pose.pose.position.x = 1.0 - 0.1 * t
    m.pose.pose.position.y = 0.5 - 0.05 * t
    m.pose.pose.orientation = yaw_to_quaternion(0.3 - 0.03 * t)
    m.twist.twist.linear.x = -0.1
    return m


def _twist(t: float) -> Twist:
    m = Twist()
    m.linear.x, m.angular.z = -0.1, 0.02 * math.sin(t)
    return m


def _goal() -> PoseStamped:
    m = PoseStamped()
    m.header.frame_id = 'odom'
    m.pose.orientation.w = 1.0
    return m


def _debug(t: float) -> Float64MultiArray:
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label=','.join(DEBUG_FIELDS), size=len(DEBUG_FIELDS),
                                        stride=len(DEBUG_FIELDS))]
    m.data = [t if f == 't' else 0.001 * (i + 1) for i, f in enumerate(DEBUG_FIELDS)]
    return m


class Publisher:
    """A node publishing a fake run (goal, odom, cmd_vel, debug) under a namespace."""

    def __init__(self, ns: str) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('fake_run', namespace=ns, context=self.ctx)
        self.pubs = {'goal_pose': self.node.create_publisher(PoseStamped, 'goal_pose', 10),
                     'odom': self.node.create_publisher(Odometry, 'odom', 10),
                     'cmd_vel': self.node.create_publisher(Twist, 'cmd_vel', 10),
                     'rmpc_node/debug': self.node.create_publisher(Float64MultiArray,
                                                                   'rmpc_node/debug', 10)}
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.sent = dict.fromkeys(self.pubs, 0)

    def wait_matched(self, n: int = 1, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while any(p.get_subscription_count() < n for p in self.pubs.values()):
            assert time.monotonic() < deadline, 'recorder did not subscribe'
            self.spin(0.05)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def publish(self, seconds: float, rate: float = 50.0, step=None) -> None:
        self.pubs['goal_pose'].publish(_goal())
        self.sent['goal_pose'] += 1
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < seconds:
            t = k / rate
            self.pubs['odom'].publish(_odom(t))
            self.pubs['cmd_vel'].publish(_twist(t))
            self.pubs['rmpc_node/debug'].publish(_debug(t))
            for key in ('odom', 'cmd_vel', 'rmpc_node/debug'):
                self.sent[key] += 1
            k += 1
            if step is not None:
                step()
            self.spin(1.0 / rate)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def ns():
    return f'/rec{uuid.uuid4().hex[:8]}'


@pytest.mark.slow
def test_recorder_writes_what_it_receives_and_rmpc_plot_renders_it(tmp_path, ns):
    pub = Publisher(ns)
    bag = tmp_path / 'bag'
    rec = RecorderNode(context=pub.ctx, parameter_overrides=[
        Parameter('output', value=str(bag)), Parameter('flush_period', value=0.1),
        Parameter('topics', value=[f'{ns}/{t}' for t in pub.pubs] + ['/not_there'])])
    pub.ex.add_node(rec)
    try:
        pub.wait_matched()
        pub.spin(0.3)
        pub.publish(1.5)
        pub.spin(0.5)
    finally:
        pub.ex.remove_node(rec)
        rec.destroy_node()
        pub.close()
    with AnyReader([bag], default_typestore=bagio.typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        raw = [(c.topic, d) for c, _, d in reader.messages()]
    assert counts == {f'{ns}/{t}': n for t, n in pub.sent.items()}
    assert types[f'{ns}/odom'] == 'nav_msgs/msg/Odometry'
    # byte-exact: the recorder stored the serialized messages as received
    first_cmd = next(d for t, d in raw if t == f'{ns}/cmd_vel')
    assert bytes(first_cmd) == serialize_message(_twist(0.0))
    png = tmp_path / 'run.png'
    assert plot.main([str(bag), '--out', str(png)]) == 0
    assert png.stat().st_size > 10000
    run = plot.load_run(bag)
    assert run['goal'] is not None and len(run['odom']['t']) == pub.sent['odom']
    assert set(DEBUG_FIELDS) <= set(run['debug'])


@pytest.mark.slow
def test_rmpc_plot_reads_a_sqlite3_bag(tmp_path):
    ts = bagio.typestore()
    bag = tmp_path / 'sqlite_bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {name: w.add_connection(topic, msgtype, typestore=ts) for name, topic, msgtype in (
            ('goal', '/goal_pose', 'geometry_msgs/msg/PoseStamped'),
            ('odom', '/odom', 'nav_msgs/msg/Odometry'),
            ('cmd', '/cmd_vel', 'geometry_msgs/msg/Twist'),
            ('debug', '/rmpc_node/debug', 'std_msgs/msg/Float64MultiArray'))}
        w.write(conns['goal'], 1_000_000_000, serialize_message(_goal()))
        for k in range(50):
            t = 0.1 * k
            stamp = 1_000_000_000 + int(t * 1e9)
            w.write(conns['odom'], stamp, serialize_message(_odom(t)))
            w.write(conns['cmd'], stamp, serialize_message(_twist(t)))
            w.write(conns['debug'], stamp, serialize_message(_debug(t)))
    assert (bag / 'sqlite_bag.db3').exists()
    png = tmp_path / 'sqlite.png'
    assert plot.main([str(bag), '--out', str(png)]) == 0
    assert png.stat().st_size > 10000
    run = plot.load_run(bag)
    assert len(run['cmd']['t']) == 50 and run['odom']['t'][0] == pytest.approx(0.0)


@pytest.mark.slow
@pytest.mark.processes
def test_a_recorder_killed_mid_run_leaves_a_readable_bag(tmp_path, ns):
    bag = tmp_path / 'killed'
    topics = [f'{ns}/odom', f'{ns}/cmd_vel', f'{ns}/goal_pose', f'{ns}/rmpc_node/debug']
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'rmpc_controller.ros.recorder_node', '--ros-args',
         '-p', f'output:={bag}', '-p', 'flush_period:=0.2',
         '-p', 'topics:=[' + ','.join(f"'{t}'" for t in topics) + ']'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    pub = Publisher(ns)
    try:
        pub.wait_matched(timeout=20.0)
        pub.spin(0.3)
        pub.publish(1.5)
        proc.send_signal(signal.SIGKILL)   # mid-run: no chance to close anything
        proc.wait(timeout=10)
        pub.publish(0.2)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pub.close()
    assert proc.returncode == -signal.SIGKILL
    # opens as it is with rosbags (the footer written at every flush is there)
    with AnyReader([bag], default_typestore=bagio.typestore()) as reader:
        got = {}
        for conn, _, data in reader.messages():
            reader.deserialize(data, conn.msgtype)
            got[conn.topic] = got.get(conn.topic, 0) + 1
    assert got[f'{ns}/odom'] > 0.3 * pub.sent['odom']   # at most one flush period lost
    assert got[f'{ns}/odom'] <= pub.sent['odom']
    assert plot.main([str(bag), '--out', str(tmp_path / 'killed.png')]) == 0
    # a copy cut at an arbitrary byte (no footer) is repaired into a readable copy
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)
    mcap = next(cut.glob('*.mcap'))
    os.truncate(mcap, mcap.stat().st_size - 1000)
    with pytest.raises(Exception):
        with AnyReader([cut], default_typestore=bagio.typestore()) as reader:
            list(reader.messages())
    reader = bagio.open_any(cut, tmp_path / 'work')
    try:
        assert reader.repaired
        n = sum(1 for _ in reader.messages())
    finally:
        reader.close()
    assert 0 < n < sum(got.values())


def test_recorder_rejects_an_existing_output(tmp_path):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        (tmp_path / 'exists').mkdir()
        with pytest.raises(FileExistsError):
            RecorderNode(context=ctx, parameter_overrides=[
                Parameter('output', value=str(tmp_path / 'exists'))])
    finally:
        rclpy.shutdown(context=ctx)


def test_repair_refuses_a_non_mcap_file(tmp_path):
    bad = tmp_path / 'x.mcap'
    bad.write_bytes(b'not an mcap')
    with pytest.raises(ValueError, match='not an mcap'):
        bagio.repair_mcap(bad, tmp_path / 'y.mcap')
    assert not Path(tmp_path / 'y.mcap').exists()
