"""Sensor simulation: truth motion, IMU, stereo camera, detections, visual odometry."""
