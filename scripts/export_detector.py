"""Export the shipped detector weights to ONNX for ONNX Runtime on the CPU:

    .venv/bin/python scripts/export_detector.py [--weights PATH] [--imgsz 768]

writes ``NAME.onnx`` beside the weights (fixed input: one 3-channel image, the camera's
frame resized to ``imgsz`` pixels wide, ``detector.yolo_imgsz``) and ``NAME.onnx.json``
with the SHA-256 of the weights it came from and the input size, which
``mlla_graph.detect.yolo`` checks before it uses the model.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from mlla_graph.config import Config
from mlla_graph.detect.yolo import IMGSZ, WEIGHTS, inference_hw, offline_ultralytics, sha256_of


def export(weights: Path, imgsz: int = IMGSZ) -> Path:
    """The ONNX model of ``weights`` for frames resized to ``imgsz`` pixels wide and its
    stamp, beside them (module doc)."""
    cam = Config().camera
    hw = inference_hw(cam.width_px, cam.height_px, imgsz)
    work = Path(tempfile.mkdtemp(prefix="mlla_onnx_"))
    offline_ultralytics(work / "ultralytics")
    from ultralytics import YOLO

    shutil.copyfile(weights, work / weights.name)  # ultralytics writes the export beside its input
    made = Path(YOLO(str(work / weights.name)).export(format="onnx", imgsz=hw, dynamic=False, simplify=True, device="cpu"))
    out = weights.with_suffix(".onnx")
    shutil.copyfile(made, out)
    weights.with_suffix(".onnx.json").write_text(json.dumps({"source_sha256": sha256_of(weights), "imgsz": list(hw)}) + "\n")
    shutil.rmtree(work, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--imgsz", type=int, default=IMGSZ, help="the inference width [px] (detector.yolo_imgsz)")
    args = ap.parse_args(argv)
    print(export(args.weights, args.imgsz))


if __name__ == "__main__":
    main()
