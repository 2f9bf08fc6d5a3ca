"""Inertial-visual fusion (#16): an IMU-driven error-state EKF over a pose source."""
