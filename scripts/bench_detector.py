"""Benchmark: the image detector's CPU latency per 640 x 480 frame, PyTorch and ONNX Runtime,
float and 8-bit (the models exported by ``scripts/export_detector.py --int8``; exported here
into a temporary copy when the shipped weights have none for the size), on rendered frames of the paper traverse, at
each inference width of ``--imgsz`` (``detector.yolo_imgsz``: the frame resized to it), on
the rows below the sky (``detector.yolo_skip_sky``, the default) and on the whole frame.

    .venv/bin/python scripts/bench_detector.py [--frames 20] [--threads N] [--imgsz 640,768]

Each backend runs ``YoloDetector.detect`` (preprocessing, inference, decoding, stereo
range) on the same frames after two warm-up frames. Prints a markdown table and replaces
the "## Detector latency" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import machine_line, replace_section  # noqa: E402
from export_detector import export, int8_images, quantize, rendered_frames  # noqa: E402

import numpy as np  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.detect.yolo import IMGSZ, WEIGHTS, YoloDetector, exported_model, offline_ultralytics, sky_rows  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="torch threads (default: the cores)")
    ap.add_argument("--imgsz", type=lambda s: [int(x) for x in s.split(",")], default=[640, IMGSZ],
                    help="inference widths, comma-separated [px] (default: 640 and detector.yolo_imgsz)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="mlla_bench_det_"))
    offline_ultralytics(work / "ultralytics")
    import torch

    sim = simulate(Config(), 0)
    cam = sim.dataset.camera
    frames = rendered_frames(sim, args.frames + 2)
    rows = []
    cases = ((s, b, sky) for s in args.imgsz for sky in (True, False) for b in ("pytorch", "onnxruntime", "onnxruntime-int8"))
    for imgsz, backend, skip_sky in cases:
        weights = WEIGHTS
        if exported_model(weights, imgsz) is None or exported_model(weights, imgsz, int8=True) is None:
            weights = work / str(imgsz) / WEIGHTS.name
            if not weights.exists():
                weights.parent.mkdir()
                shutil.copyfile(WEIGHTS, weights)
                quantize(export(weights, imgsz), int8_images())
        det = YoloDetector(cam, weights, backend=backend, imgsz=imgsz, skip_sky=skip_sky)
        ms = []
        for i, f in enumerate(frames):
            t0 = time.perf_counter()
            det.detect(0.0, f.image, f.depth_m)
            ms.append(1e3 * (time.perf_counter() - t0))
            # The first call sets the predictor up, and ultralytics' select_device sets torch
            # to min(8, cores - 1) threads on a CPU: set them after it.
            torch.set_num_threads(args.threads)
        ms = np.array(ms[2:])
        rows.append(f"| {imgsz} | {'below the sky' if skip_sky else 'whole'} | {backend} | {np.median(ms):.1f} | "
                    f"{np.percentile(ms, 90):.1f} | {ms.max():.1f} |")
    shown = np.mean([1.0 - sky_rows(f.image) / f.image.shape[0] for f in frames[2:]])
    body = (f"Command: `python scripts/bench_detector.py --frames {args.frames} --threads {args.threads} "
            f"--imgsz {','.join(map(str, args.imgsz))}"
            + f"`  \nMachine: {machine_line()}; torch threads {torch.get_num_threads()}. YOLO26n, one 640 x 480 grey frame "
            f"(as 3 channels) per call, resized to the inference width (both sides), `YoloDetector.detect` end to end, "
            f"{args.frames} rendered paper frames; below the sky: the rows the model sees, {shown:.2f} of the frame's on "
            "average (`detector.yolo_skip_sky`).\n\n"
            "| inference width [px] | rows | backend | median [ms] | p90 [ms] | max [ms] |\n|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n")
    print(body)
    replace_section("Detector latency", body)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
