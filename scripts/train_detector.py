"""One training round of the YOLO26n crater / rock detector, offline: fine-tune the shipped
weights (``--from scratch``: ``yolo26n.yaml``, nothing can be downloaded) on a data set of
``scripts/detector_data.py``, validate the new and the shipped weights on its validation
split (held-out seeds), and append a row to the rounds table of ``docs/detector.md``. The
new weights stay in ``--work``: they ship by the campaign rule (docs/detector.md), with
their ONNX export and their calibration, never by a higher mAP50 alone (R8-R11, R13 and
R18 had one and navigated worse; weights copied without their export and calibration
would run without either, the boxes then taken for exact).

    .venv/bin/python scripts/train_detector.py --data DIR/data.yaml [--hours 1.4 | --epochs N]
        [--imgsz 768] [--val-imgsz 768] [--batch 8] [--device cpu] [--threads 1] [--work DIR] [--from shipped|scratch|PATH] [--warmup E]
        [--lr0 0.01] [--close-mosaic 10] [--scale 0.5] [--workers 2] [--cache-ram]

``--hours`` bounds the wall time (ultralytics' ``time``: the epochs and the learning-rate
schedule are fitted to it after the first epoch; ultralytics closes the mosaic for the last
``--close-mosaic`` epochs of the fitted count, so its default 10 closes it from the second
epoch of any round fitted to fewer than 11: R11-R15). Both weights are validated at ``--val-imgsz``,
the width the detector runs at, whatever width they were trained at (R7, trained at 640,
gains more at 768 than R8 fine-tuned at 768: docs/detector.md). On a CPU ultralytics sets torch to
min(8, cores - 1) threads; ``--threads`` sets it. The round's weights and its validation
plots stay in ``--work``. A data set whose ``path`` is relative is read from beside its
``data.yaml`` (a packed set on the device machine: ``scripts/device_round.py``).

Nothing of it needs polars (ultralytics reads its results.csv with it at each checkpoint:
``CsvTrainer`` reads it with the csv module), and on a GPU ultralytics' AMP check, which
loads yolo26n.pt from the hub, is skipped: AMP stays on, as ultralytics leaves it when the
check cannot download.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import ROOT  # noqa: E402

from mlla_graph.detect.yolo import IMGSZ, WEIGHTS, offline_ultralytics  # noqa: E402

DOC = ROOT / "docs" / "detector.md"
ROUND_ROW = re.compile(r"^\| R\d+ \| \d{4}-\d{2}-\d{2} \|", re.M)  # a row of the rounds table (other tables name rounds too)
TABLE_HEAD = ("| round | date | from | device | train / val images | epochs | imgsz | minutes | val mAP50 | "
              "mAP50-95 | AP50 rimmed / flat / rock | shipped |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n")


def results_columns(path: Path) -> dict[str, list[float]]:
    """results.csv as {column: the epochs' values}, what ultralytics keeps in a checkpoint's
    ``train_results`` ({} when it cannot be read, as ultralytics has it)."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        return {k.strip(): [float(r[k]) for r in rows] for k in (rows[0] if rows else {})}
    except (OSError, ValueError, TypeError):
        return {}


def data_root(data: Path, spec: dict) -> Path:
    """The folder of the data set a data.yaml ``data`` (read as ``spec``) names: its ``path``,
    a relative one beside ``data``, none the yaml's folder (as ultralytics has it)."""
    root = Path(spec.get("path") or ".")
    return root if root.is_absolute() else (data.parent / root).resolve()


def resolved_data(data: Path, work: Path) -> tuple[Path, dict]:
    """``data`` with its ``path`` made absolute (``data_root``): the data.yaml to train on (a
    copy in ``work`` where it was not) and its spec."""
    spec = yaml.safe_load(data.read_text())
    if Path(spec.get("path") or ".").is_absolute():
        return data, spec
    spec["path"] = str(data_root(data, spec))
    work.mkdir(parents=True, exist_ok=True)
    out = work / "data.yaml"
    out.write_text(yaml.safe_dump(spec))
    return out, spec


def validate(weights: Path, data: Path, imgsz: int, device: str, work: Path, name: str):
    from ultralytics import YOLO

    return YOLO(str(weights)).val(data=str(data), imgsz=imgsz, batch=8, device=device, plots=True, project=str(work),
                                  name=name, exist_ok=True, verbose=False)


def append_round(row: str) -> None:
    """Append a row to the table under '## Rounds' of docs/detector.md (made if missing)."""
    text = DOC.read_text() if DOC.exists() else "# The image detector\n"
    if "\n## Rounds\n" not in text:
        text = text.rstrip() + "\n\n## Rounds\n\n" + TABLE_HEAD
    head, _, tail = text.partition("\n## Rounds\n")
    section, sep, rest = tail.partition("\n## ")
    lines = section.rstrip("\n").split("\n") + [row]
    DOC.write_text(head + "\n## Rounds\n" + "\n".join(lines) + "\n" + (sep + rest if sep else ""))


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="data.yaml of scripts/detector_data.py")
    ap.add_argument("--hours", type=float, default=None, help="wall-time bound of the training [h]")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--imgsz", type=int, default=IMGSZ, help="training and validation size [px] (default: "
                    "detector.yolo_imgsz, the width the detector runs frames at)")
    ap.add_argument("--val-imgsz", type=int, default=IMGSZ, help="validation size of the new and the shipped weights "
                    "[px] (default: detector.yolo_imgsz)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--device", default="cpu", help='"cpu" or a CUDA device index such as "0"')
    ap.add_argument("--threads", type=int, default=None, help="torch threads on a CPU (default: ultralytics' choice)")
    ap.add_argument("--from", dest="start", default="shipped", help="shipped | scratch | a checkpoint path")
    ap.add_argument("--warmup", type=float, default=None,
                    help="warm-up epochs (default: 3 from scratch, 0 when fine-tuning: a round of a few epochs would spend "
                    "them all warming up)")
    ap.add_argument("--lr0", type=float, default=0.01,
                    help="initial SGD learning rate (fine-tuning at 0.01 costs a round its first epochs: R6 0.175 -> 0.135 "
                    "after epoch 1, R7 0.193 -> 0.151)")
    ap.add_argument("--close-mosaic", type=int, default=10,
                    help="last epochs trained without the mosaic (ultralytics' close_mosaic; 0: the mosaic throughout)")
    ap.add_argument("--scale", type=float, default=0.5,
                    help="random zoom of the training images, 1 +- scale (ultralytics' scale: at 0.5 a crater 3 px tall "
                    "shrinks to 1.5)")
    ap.add_argument("--workers", type=int, default=2, help="data-loading workers on a GPU (on a CPU ultralytics uses none)")
    ap.add_argument("--cache-ram", action="store_true", help="decode the training and validation images once into memory")
    ap.add_argument("--work", type=Path, default=None, help="work directory (default: a temporary one)")
    ap.add_argument("--no-row", action="store_true", help="print the round's row only, not into docs/detector.md (tests, "
                    "the device machine's copy)")
    return ap


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="mlla_yolo_"))
    offline_ultralytics(work / "ultralytics")
    import torch
    from ultralytics import YOLO
    from ultralytics.engine import trainer as engine_trainer
    from ultralytics.models.yolo.detect import DetectionTrainer
    from ultralytics.utils import torch_utils

    class CsvTrainer(DetectionTrainer):
        def read_results_csv(self) -> dict[str, list[float]]:
            return results_columns(Path(self.csv))

    if args.device != "cpu":
        engine_trainer.check_amp = lambda model: True
    if args.threads:
        torch_utils.NUM_THREADS = args.threads  # ultralytics resets torch's threads to this at training start
        torch.set_num_threads(args.threads)
    start = {"shipped": str(WEIGHTS), "scratch": "yolo26n.yaml"}.get(args.start, args.start)
    data, spec = resolved_data(args.data, work)
    n_img = {s: len(list((Path(spec["path"]) / spec[s]).glob("*.jpg"))) for s in ("train", "val")}
    t0 = time.perf_counter()
    YOLO(start).train(
        trainer=CsvTrainer, data=str(data), epochs=args.epochs, time=args.hours, imgsz=args.imgsz, batch=args.batch,
        device=args.device, workers=args.workers, cache="ram" if args.cache_ram else False, amp=args.device != "cpu",
        plots=False, project=str(work), name="train", exist_ok=True, seed=0,
        deterministic=True, optimizer="SGD", lr0=args.lr0, close_mosaic=args.close_mosaic, scale=args.scale, patience=1000, verbose=False,
        warmup_epochs=(3.0 if args.start == "scratch" else 0.0) if args.warmup is None else args.warmup,
    )
    minutes = (time.perf_counter() - t0) / 60
    best = work / "train" / "weights" / "best.pt"
    new = validate(best, data, args.val_imgsz, args.device, work, "val_new")
    old = validate(WEIGHTS, data, args.val_imgsz, args.device, work, "val_shipped") if WEIGHTS.exists() else None
    epochs = len((work / "train" / "results.csv").read_text().strip().splitlines()) - 1  # a header, then one row an epoch
    n_round = len(ROUND_ROW.findall(DOC.read_text())) + 1 if DOC.exists() else 1
    per_class = " / ".join(f"{v:.3f}" for v in new.box.ap50)
    shipped = "no: the campaign rule decides" + (f" (the shipped weights: {old.box.map50:.3f})" if old else "")
    sizes = f"{args.imgsz}" + (f" (val {args.val_imgsz})" if args.val_imgsz != args.imgsz else "")
    row = (f"| R{n_round} | {date.today()} | {args.start} | {args.device} | {n_img['train']} / {n_img['val']} | {epochs} | "
           f"{sizes} | {minutes:.0f} | {new.box.map50:.3f} | {new.box.map:.3f} | {per_class} | {shipped} |")
    if not args.no_row:
        append_round(row)
    print(row)
    print(f"work: {work}")


if __name__ == "__main__":
    main()
