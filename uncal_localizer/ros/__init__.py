"""ROS 2 shells: message conversion and node helpers (these modules import rclpy)."""
