"""ROS 2 nodes: the only place that imports rclpy or message types."""
