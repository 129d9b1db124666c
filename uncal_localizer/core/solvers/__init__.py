"""Pose solvers, one per file, each a pure function: inputs -> list of Candidate."""
