"""State estimators fusing IMU, visual odometry and absolute fixes: an error-state EKF
(``ekf``) and a GTSAM factor graph (``graph``), both fed by the same MLLA matcher."""
