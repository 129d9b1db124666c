"""Command-line tools: replay and batches, expectations, the simulator (ROS-free); the demo."""
