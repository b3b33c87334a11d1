"""``rmpc_record``: record chosen topics to a rosbag2 (mcap) with rclpy and rosbags only.

Each topic is subscribed with ``raw=True`` as soon as it appears in the graph (its type is
taken from the graph), and the serialized CDR bytes are written as received, stamped with
the node clock's receive time (as ``ros2 bag record`` does). The bag is written by
:class:`rmpc_controller.io.bagio.CrashSafeBagWriter`: it is readable at any time, and a
recorder killed (even with SIGKILL) loses at most the last ``flush_period``.

Parameters: :class:`RecorderConfig`; ``topics`` are names (relative names are resolved in the
node's namespace), ``output`` must not exist.

Run: ``rmpc_record --ros-args -p output:=runs/bag1 -p topics:="['/odom', '/cmd_vel']"``.
"""

from __future__ import annotations

import importlib
import sys
import threading
import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from rmpc_controller.core.schema import ConfigError
from rmpc_controller.io.bagio import CrashSafeBagWriter
from rmpc_controller.io.record_config import RecorderConfig
from rmpc_controller.ros.entry import run_node
from rmpc_controller.ros.params import declare_parameters


def message_class(type_name: str):
    """Python class of a ROS type name like ``nav_msgs/msg/Odometry``."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class RecorderNode(Node):
    """Records topics to a crash-safe mcap rosbag2 (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmpc_record', **kwargs)
        cfg = RecorderConfig.from_dict(
            declare_parameters(self, RecorderConfig.schema(), read_only=True,
                               cli_args=kwargs.get('cli_args')))
        self.topics = [self.resolve_topic_name(t) for t in cfg.topics if t]
        if not self.topics:
            raise ValueError('topics (=[]) must name at least one topic')
        out = cfg.output or time.strftime('rmpc_%Y%m%d_%H%M%S')
        self.writer = CrashSafeBagWriter(out)
        self._lock = threading.Lock()
        self.qos = QoSProfile(depth=cfg.qos_depth)
        self.subscribed: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self._subs = []
        self.create_timer(cfg.discovery_period, self._discover)
        self.create_timer(cfg.flush_period, self.flush)
        self._discover()
        self.get_logger().info(f'recording {len(self.topics)} topic(s) to {out}')

    def _discover(self) -> None:
        wanted = [t for t in self.topics if t not in self.subscribed]
        if not wanted:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in wanted:
            names = types.get(topic)
            if not names:
                continue
            type_name = names[0]
            try:
                cls = message_class(type_name)
                with self._lock:
                    tid = self.writer.add_topic(topic, type_name)
            except Exception as e:  # noqa: BLE001 - an unknown type must not stop the rest
                self.get_logger().error(f'cannot record {topic} ({type_name}): {e}')
                self.subscribed[topic] = 0
                continue
            self.subscribed[topic] = tid
            self.received[topic] = 0
            self._subs.append(self.create_subscription(
                cls, topic, self._callback(topic, tid), self.qos, raw=True))
            self.get_logger().info(f'recording {topic} [{type_name}]')

    def _callback(self, topic: str, tid: int):
        def on_message(data: bytes) -> None:
            stamp = self.get_clock().now().nanoseconds
            with self._lock:
                if not self.writer.closed:
                    self.writer.write(tid, stamp, data)
                    self.received[topic] += 1
        return on_message

    def flush(self) -> None:
        """Write the buffered messages and a valid footer to disk."""
        with self._lock:
            self.writer.flush()

    def close(self) -> None:
        """Flush and close the bag (idempotent)."""
        with self._lock:
            self.writer.close()

    def destroy_node(self) -> None:
        """Close the bag, then the node."""
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``rmpc_record`` (stops on SIGINT / SIGTERM, closing the bag)."""
    return run_node('rmpc_record', RecorderNode, args, config_errors=(ConfigError, ValueError),
                    startup_errors=(FileExistsError,))

if __name__ == '__main__':
    sys.exit(main())
