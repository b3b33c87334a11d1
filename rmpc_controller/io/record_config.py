"""Parameters of the recorder ``rmpc_record`` (the topics of a run, the bag, its flushing).

Apart from the node (``rmpc_controller.ros.recorder_node``), so that the parameter rules that
need every node's names read them without importing a node.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from rmpc_controller.core.schema import Config, param

__all__ = ['DEFAULT_TOPICS', 'RecorderConfig']

#: the topics of a run (controller, bridge, simulated drives); relative, so that under a
#: namespace they are the robot's own (``/diagnostics`` and ``/tf`` are shared by every robot)
DEFAULT_TOPICS = ('goal_pose', 'odom', 'cmd_vel', 'rmpc_node/debug', 'rmpc_node/predicted_path',
                  'joint_states', '/diagnostics', '/tf', 'rmpc_drive_sim/ground_truth')


@dataclass(frozen=True)
class RecorderConfig(Config):
    """Parameters of ``rmpc_record`` (all read-only)."""

    topics: tuple[str, ...] = param(DEFAULT_TOPICS, 'topics to record')
    output: str = param('', 'bag directory to create (empty: rmpc_<date>_<time>)')
    flush_period: float = param(0.5, 'period of writing to disk [s] (at most this is lost on a '
                                'kill)', lo=0.01, hi=60.0)
    discovery_period: float = param(0.2, 'period of looking for the topics in the graph [s]',
                                    lo=0.01, hi=60.0)
    qos_depth: int = param(100, 'history depth of the subscriptions', lo=1, hi=100000)

    KIND: ClassVar[str] = 'recorder'
