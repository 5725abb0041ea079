# The paper scenario with every label of the rendered frames as a box (what the image shows,
# the YOLO training labels' rule; docs/detector.md): the bound of a detector trained on these
# labels. Every key not named here is configs/paper.yaml's.
# Use: mlla montecarlo --config configs/paper_labels.yaml --runs 5 --first-seed 70 --estimators ekf+mlla graph+mlla-absolute --no-crb
detector:
  source: labels  # each label's own box at confidence 0.99, ranged on the stereo depth as YOLO's boxes are
camera:
  frame_rate_hz: 1.0  # rendered frames per second [Hz], as configs/paper_yolo.yaml's
