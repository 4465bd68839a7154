"""Tracking: one Kalman filter per pedestrian fusing RGB boxes, depth boxes and optical flow."""
