"""Desired trajectories: pose, velocity and acceleration with consistent derivatives."""
