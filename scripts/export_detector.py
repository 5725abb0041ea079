"""Export the shipped detector weights to ONNX for ONNX Runtime on the CPU:

    .venv/bin/python scripts/export_detector.py [--weights PATH]

writes ``NAME.onnx`` beside the weights (fixed input: one 3 x 480 x 640 image, the camera's
frame) and ``NAME.onnx.json`` with the SHA-256 of the weights it came from, which
``mlla_graph.detect.yolo`` checks before it uses the model.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from mlla_graph.detect.yolo import WEIGHTS, offline_ultralytics, sha256_of

IMAGE_HW = (480, 640)


def export(weights: Path) -> Path:
    """The ONNX model of ``weights`` and its stamp, beside them (module doc)."""
    work = Path(tempfile.mkdtemp(prefix="mlla_onnx_"))
    offline_ultralytics(work / "ultralytics")
    from ultralytics import YOLO

    shutil.copyfile(weights, work / weights.name)  # ultralytics writes the export beside its input
    made = Path(YOLO(str(work / weights.name)).export(format="onnx", imgsz=IMAGE_HW, dynamic=False, simplify=True, device="cpu"))
    out = weights.with_suffix(".onnx")
    shutil.copyfile(made, out)
    weights.with_suffix(".onnx.json").write_text(json.dumps({"source_sha256": sha256_of(weights), "imgsz": list(IMAGE_HW)}) + "\n")
    shutil.rmtree(work, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    args = ap.parse_args(argv)
    print(export(args.weights))


if __name__ == "__main__":
    main()
