"""The stack in one process: each node spun by its own executor thread (``rmpc_demo``).

:class:`ThreadStack` builds the controller, the CAN bridge, the simulated drives and the
recorder of a :class:`~.plan.RunPlan` in one rclpy context of the run's DDS domain, the bridge
and the simulated drives on one python-can virtual channel, and a node of its own that
publishes the goal.  It is a :class:`~.interface.Stack`, as the process stack is.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import numpy as np

from rmpc_controller.core.chained import pose_error
from rmpc_controller.tools.stack.plan import RunPlan

__all__ = ['Spinner', 'ThreadStack', 'parameters', 'publish_goal', 'wait_for']


def publish_goal(node, pub, frame_id: str, goal_odom: np.ndarray) -> float:
    """Publish ``goal_odom`` (x, y, theta in ``frame_id``); return ``time.monotonic()``."""
    from rmpc_controller.ros.conversions import pose_stamped_msg
    pub.publish(pose_stamped_msg(node.get_clock().now().to_msg(), frame_id, goal_odom))
    return time.monotonic()


def parameters(values: dict[str, Any]):
    """Return rclpy Parameters of a name -> value mapping (a node's parameter_overrides)."""
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in values.items()]


class Spinner:
    """One executor per node, each in a thread (like separate processes)."""

    def __init__(self, context) -> None:
        self.context = context
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.executors = []

    def add(self, node) -> None:
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=self.context)
        ex.add_node(node)
        self.executors.append(ex)

        def spin() -> None:
            while not self.stop.is_set():
                try:
                    ex.spin_once(timeout_sec=0.05)
                except Exception as e:  # noqa: BLE001 - log and keep the others running
                    print(f'rmpc_demo: executor of {node.get_name()}: {e!r}', file=sys.stderr)
        th = threading.Thread(target=spin, name=f'spin-{node.get_name()}', daemon=True)
        self.threads.append(th)
        th.start()

    def shutdown(self) -> None:
        """Stop every executor (once; a second call does nothing)."""
        if self.stop.is_set():
            return
        self.stop.set()
        for th in self.threads:
            th.join(timeout=5.0)
        for ex in self.executors:
            ex.shutdown(timeout_sec=1.0)


def wait_for(pred, timeout: float, what: str) -> None:
    """Wait until ``pred()`` holds; TimeoutError naming ``what`` after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f'rmpc_demo: timed out waiting for {what}')
        time.sleep(0.02)


class ThreadStack:
    """The run's nodes (controller, bridge, drive simulator, recorder, goal publisher).

    Each node is spun by its own executor thread, all in one rclpy context of the run's DDS
    domain, the bridge and the simulated drives on one python-can virtual channel.
    """

    def __init__(self, plan: RunPlan) -> None:
        import can
        import rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=plan.domain_id)
        self.buses = [can.Bus(interface='virtual', channel=plan.channel) for _ in range(2)]
        self.nodes: dict[str, Any] = {}
        self.spinner = Spinner(self.context)

    def build(self, plan: RunPlan) -> None:
        """Create the nodes, start spinning them, and wait until the graph is connected."""
        from geometry_msgs.msg import PoseStamped
        import rclpy

        from rmpc_controller.ros.can_bridge_node import CanBridgeNode
        from rmpc_controller.ros.controller_node import RmpcNode
        from rmpc_controller.ros.drive_sim_node import DriveSimNode
        from rmpc_controller.ros.recorder_node import RecorderNode
        ctx, nodes, ns = self.context, self.nodes, plan.namespace
        self.sim = nodes['sim'] = DriveSimNode(
            self.buses[1], conditions=plan.road, drive_kwargs=plan.drive_kwargs, context=ctx,
            namespace=ns, parameter_overrides=parameters(plan.sim_params))
        self.record = nodes['record'] = RecorderNode(
            context=ctx, namespace=ns,
            parameter_overrides=parameters({'output': str(plan.bag), 'flush_period': 0.5}))
        self.bridge = nodes['bridge'] = CanBridgeNode(
            self.buses[0], context=ctx, namespace=ns,
            parameter_overrides=parameters(plan.bridge_params))
        self.ctrl = nodes['ctrl'] = RmpcNode(context=ctx, namespace=ns,
                                             parameter_overrides=parameters(plan.ctrl_params))
        # the goal publisher (and the node any one may read the ROS graph with, as ProcStack's)
        self.node = nodes['demo'] = rclpy.create_node('rmpc_demo', context=ctx, namespace=ns)
        self.goal_pub = self.node.create_publisher(PoseStamped, 'goal_pose', 10)
        for node in nodes.values():
            self.spinner.add(node)
        wait_for(lambda: self.bridge.enabled, 10.0, 'drives enabled')
        wait_for(lambda: len([t for t, i in self.record.subscribed.items() if i]) >= 6, 10.0,
              'recorder subscribed')
        wait_for(lambda: self.goal_pub.get_subscription_count() >= 2, 10.0, 'goal_pose matched')
        wait_for(lambda: self.ctrl.odom_pose is not None, 5.0, 'odometry at the controller')
        time.sleep(0.3)  # let the recorder's subscriptions match their publishers

    def send_goal(self, goal_odom: np.ndarray) -> float:
        """Publish the goal (odom frame); return the time it was sent (``time.monotonic``)."""
        return publish_goal(self.node, self.goal_pub, self.ctrl.odom_frame_id, goal_odom)

    def final_state(self, goal_odom: np.ndarray) -> dict[str, Any]:
        """Stop the executors and return what the summary needs from the nodes.

        Nothing spins once this is read, so the bridge's counters (CAN cycles) and the bag's
        message counts are of the same run: no CAN cycle's odometry can reach the recorder
        after the counters are taken.
        """
        self.spinner.shutdown()
        p50, p99 = self.ctrl.tick_time_percentiles()
        status = self.bridge.status()
        drives = {name: {k: d[k] for k in ('tpdo1_rx', 'heartbeats_rx', 'emcy_rx',
                                           'last_emcy', 'state')}
                  for name, d in status['drives'].items()}
        return {
            'tick_p50': p50, 'tick_p99': p99, 'bridge_status': status,
            'counters': dict(self.ctrl.counters), 'drives': drives,
            'sim_emcy': {name: [f'0x{c:04X}' for c in codes]
                         for name, codes in self.sim.emcy_sent().items()},
            'true_final': pose_error(self.sim.true_pose(), goal_odom),
            'odom_final': pose_error(self.bridge.odometry_pose(), goal_odom),
        }

    def close(self) -> None:
        """Stop the executors, destroy the nodes, shut the buses and the context down."""
        import rclpy
        self.spinner.shutdown()
        for key in ('record', 'ctrl', 'bridge', 'demo', 'sim'):
            if key in self.nodes:
                try:
                    self.nodes[key].destroy_node()
                except Exception as e:  # noqa: BLE001 - keep shutting the rest down
                    print(f'rmpc_demo: destroying {key}: {e!r}', file=sys.stderr)
        for b in self.buses:
            b.shutdown()
        rclpy.try_shutdown(context=self.context)
