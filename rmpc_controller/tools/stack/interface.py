"""What a stack offers a run, in threads (:class:`~.threads.ThreadStack`) or in processes.

A run (``rmpc_demo``, ``rmpc_faults``, the tests) uses only these.  In the thread stack the
views are the nodes themselves (:class:`~rmpc_controller.ros.controller_node.RmpcNode`, the
bridge and simulator nodes); in the process stack (:class:`~.processes.ProcStack`) they are read
from the nodes' topics and ``/diagnostics``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from rmpc_controller.tools.stack.plan import RunPlan

__all__ = ['BridgeView', 'ControllerView', 'SimulatorView', 'Stack']


class ControllerView(Protocol):
    """The controller as a run sees it."""

    odom_frame_id: str

    @property
    def counters(self) -> dict[str, int]:
        """Its counters (goals_reached, ticks, rejected_odom, ...)."""

    @property
    def state(self) -> Any:
        """What it is doing (idle, active, goal reached, ...)."""

    @property
    def odom_pose(self) -> np.ndarray | None:
        """The latest odometry pose it took (None before the first)."""

    def tick_time_percentiles(self) -> tuple[float, float]:
        """p50 and p99 of its tick time [s]."""


class BridgeView(Protocol):
    """The CAN bridge as a run sees it."""

    @property
    def enabled(self) -> bool:
        """Whether both drives are enabled."""

    @property
    def faults(self) -> list[str]:
        """Its latched faults."""

    def odometry_pose(self) -> np.ndarray:
        """Return its latest odometry pose."""

    def status(self) -> dict[str, Any]:
        """Return its counters, faults, drives and SYNC period statistics."""


class SimulatorView(Protocol):
    """The simulated drives and plant as a run sees them."""

    def true_pose(self) -> np.ndarray:
        """Return the plant's true pose in ``odom``."""

    def emcy_sent(self) -> dict[str, list[int]]:
        """Return the EMCY codes each simulated drive sent."""


class Stack(Protocol):
    """The nodes of one run (one robot)."""

    ctrl: ControllerView
    bridge: BridgeView
    sim: SimulatorView
    node: Any   # an rclpy node of the run's own, to publish and to read the ROS graph with

    def build(self, plan: RunPlan) -> None:
        """Start the nodes; return once the graph is connected and the drives enabled."""

    def send_goal(self, goal_odom: np.ndarray) -> float:
        """Publish the goal (odom frame); return when it was sent (``time.monotonic``)."""

    def final_state(self, goal_odom: np.ndarray) -> dict[str, Any]:
        """Stop and return what the summary needs (counters, final errors, ...)."""

    def close(self) -> None:
        """Stop every node and free the bus and the context."""
