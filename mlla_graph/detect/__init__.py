"""Image detection: the YOLO26n detector and its training data from rendered frames."""
