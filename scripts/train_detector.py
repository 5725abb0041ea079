"""Train the YOLO26n crater / rock detector on rendered frames, offline, from scratch
(``yolo26n.yaml``: no pretrained weights can be downloaded), and ship its weights.

    .venv/bin/python scripts/train_detector.py [--train-seeds 1 2 3 4 5] [--val-seeds 6]
        [--every 30] [--epochs 30] [--imgsz 512] [--batch 8] [--device cpu] [--tile PX] [--work DIR]

Renders every ``every``-th frame of each seed's paper traverse with its semantic-camera
labels (``mlla_graph.detect.training``), trains on ``device`` ("cpu", or a CUDA index such
as "0"), copies the best weights to ``mlla_graph/detect/weights/yolo26n_lunar.pt`` and
replaces the section "## Detector" of BENCHMARKS.md with the validation figures and the
time taken. From scratch the model needs many thousands of iterations: on the 2-core CPU
an epoch of 205 images at 512 px takes ~75 s, and after 7 epochs (182 iterations) the
validation mAP50 was still below 1e-4; use a GPU and hundreds of epochs.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import ROOT, machine_line, replace_section  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.detect.training import write_training_set  # noqa: E402
from mlla_graph.detect.yolo import WEIGHTS, offline_ultralytics  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--val-seeds", type=int, nargs="+", default=[6])
    ap.add_argument("--every", type=int, default=30)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--imgsz", type=int, default=512)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--tile", type=int, default=None, help="train on square tiles of this size [px] at full resolution")
    ap.add_argument("--device", default="cpu", help='"cpu" or a CUDA device index such as "0"')
    ap.add_argument("--work", help="work directory (default: a temporary one)")
    args = ap.parse_args()
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="mlla_yolo_"))
    offline_ultralytics(work / "ultralytics")
    from ultralytics import YOLO

    t0 = time.perf_counter()
    counts = write_training_set(Config(), {"train": args.train_seeds, "val": args.val_seeds}, args.every, work / "data",
                                tile_px=args.tile)
    t_data = time.perf_counter() - t0
    model = YOLO("yolo26n.yaml")
    t1 = time.perf_counter()
    model.train(
        data=str(work / "data" / "data.yaml"), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, device=args.device, workers=2,
        amp=False, plots=False, project=str(work / "runs"), name="train", exist_ok=True, seed=0, deterministic=True,
        optimizer="SGD", lr0=0.01,  # from scratch: the "auto" choice (AdamW at ~7e-4 for short runs) learns too slowly
    )
    t_train = time.perf_counter() - t1
    best = work / "runs" / "train" / "weights" / "best.pt"
    metrics = YOLO(str(best)).val(data=str(work / "data" / "data.yaml"), imgsz=640, batch=args.batch, device=args.device, plots=False,
                                  project=str(work / "runs"), name="val", exist_ok=True)
    WEIGHTS.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(best, WEIGHTS)
    per_class = " / ".join(f"{metrics.box.ap50[i]:.3f}" for i in range(len(metrics.box.ap50)))
    cmd = (f"python scripts/train_detector.py --train-seeds {' '.join(map(str, args.train_seeds))} --val-seeds "
           f"{' '.join(map(str, args.val_seeds))} --every {args.every} --epochs {args.epochs} --imgsz {args.imgsz} --batch "
           f"{args.batch} --device {args.device}" + (f" --tile {args.tile}" if args.tile else ""))
    body = (
        f"Command: `{cmd}`  \nMachine: {machine_line()}, training on {args.device}. Training images "
        f"{counts['train']}, validation {counts['val']} (rendered {t_data:.0f} s); training {t_train / 60:.1f} min; "
        f"weights `{WEIGHTS.relative_to(ROOT)}` ({WEIGHTS.stat().st_size / 1e6:.1f} MB).\n\n"
        "| validation at 640 px | mAP50 | mAP50-95 | precision | recall | AP50 rimmed / flat / rock |\n|---|---|---|---|---|---|\n"
        f"| YOLO26n from scratch | {metrics.box.map50:.3f} | {metrics.box.map:.3f} | {metrics.box.mp:.3f} | "
        f"{metrics.box.mr:.3f} | {per_class} |\n\nThe paper's YOLO26n (pretrained, real-size data set): mAP50 0.987, "
        "mAP50-95 0.897.\n"
    )
    print(body)
    replace_section("Detector", body)


if __name__ == "__main__":
    main()
