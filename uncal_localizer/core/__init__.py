"""ROS-free core: invariants, solvers, robust estimation and refinement (numpy/scipy only)."""
