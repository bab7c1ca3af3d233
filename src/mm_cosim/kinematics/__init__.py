"""Kinematics: mecanum allocation, body/inertial Jacobians, arm FK/IK."""
