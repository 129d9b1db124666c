"""Executables: thin ROS 2 nodes over the ROS-free pipeline."""
