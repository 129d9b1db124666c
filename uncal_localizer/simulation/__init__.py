"""Scenario simulator: camera trajectories, changing internals and detections (ROS-free)."""
