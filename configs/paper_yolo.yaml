# The paper scenario with YOLO26n on rendered images instead of the semantic camera's
# ground-truth detections; every key not named here is configs/paper.yaml's.
# Use: mlla simulate --config configs/paper_yolo.yaml --seed 0 --out runs/yolo-seed0
detector:
  source: yolo  # YOLO26n (mlla_graph/detect/weights/yolo26n_lunar.pt) on frames rendered under the 7.5 deg sun
  yolo_confidence: 0.25  # smallest confidence kept [-] (RESULTS.md: with the R3 weights 0.25 beats 0.05, whose boxes flood the matcher with wrong fixes)
camera:
  frame_rate_hz: 1.0  # rendered and detected frames per second [Hz] (the estimators match one frame per second; ~0.6 s per frame)
