"""Ship a training round's weights by the campaign rule of docs/detector.md, in two steps:

    .venv/bin/python scripts/ship_detector.py stage --weights RUN/best.pt --out CAND [--val DIR] [--boxes FILE.npz]
        [--force]
    (the two YOLO campaigns it prints, about 20 minutes on the 2 cores)
    .venv/bin/python scripts/ship_detector.py ship --candidate CAND --a SHIPPED_70 SHIPPED_75 --b CAND_70 CAND_75

``stage`` writes the candidate folder, which appears only complete: the weights without their
optimizer's state (``NAME.pt``: ultralytics' ``strip_optimizer``; a finished round's best.pt
already is, and is copied as it is), their ONNX export and its 8-bit copy
(``export_detector.py``), their calibration on the held-out seeds below the sky
(``calibrate_detector.py``; ``--boxes`` keeps its held-out boxes for a second stage of the
same weights, ``calibration.md`` its section of docs/detector.md), ``campaign.yaml`` (the
YOLO campaign, configs/paper_yolo.yaml, with ``detector.yolo_weights`` the candidate's) and,
with ``--val``, the validation figures of ``train_detector.py``'s ``val_new``; then it prints
the campaigns' commands.

``ship`` pairs the campaigns seed by seed (``mlla compare``) and copies the candidate into
the package only when the rule holds: every estimator's mean paired RMSE difference B - A at
or below 0 over at least ``--min-seeds`` seeds (ten: five seeds resolve about 0.03 m), A's
campaigns run with the shipped weights and B's with the candidate's, their configurations
otherwise the same, and the candidate's exports and calibration stamped with its weights. It
exits 1 when the rule does not hold, 2 on bad input, the package untouched either way. The
files are written beside the shipped ones under hidden names and then renamed into place one
after the other, so that the weights, exports and calibration change together; the figures
and docs/detector.md's "Held-out frames" follow. The rounds table's row and the section on the
shipped weights are the round's account, written by hand.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import yaml  # noqa: E402
from benchlib import ROOT, replace_section  # noqa: E402

from mlla_graph import MllaError  # noqa: E402
from mlla_graph.data.atomic import atomic_directory  # noqa: E402
from mlla_graph.detect.calibration import calibration_path  # noqa: E402
from mlla_graph.detect.yolo import WEIGHTS, sha256_of  # noqa: E402
from mlla_graph.eval.compare import PairedRow, paired, paired_table  # noqa: E402
from mlla_graph.eval.store import open_results  # noqa: E402

CAMPAIGN = ROOT / "configs" / "paper_yolo.yaml"
FIGURES = {"BoxPR_curve.png": "shipped_pr_curve.png", "confusion_matrix_normalized.png": "shipped_confusion_matrix.png"}
SECTION = "Held-out frames"
MIN_SEEDS = 10
# The campaign of docs/detector.md's rule, per half of the ten seeds.
CAMPAIGN_ARGS = "--runs 5 --estimators ekf+mlla graph+mlla-absolute --no-crb --workers 2"


def shipped_files(weights: Path) -> list[Path]:
    """The files that ship with ``weights``: they, their float and 8-bit ONNX models with
    their stamps, and their calibration."""
    onnx, int8 = weights.with_suffix(".onnx"), weights.with_suffix(".int8.onnx")
    return [weights, onnx, onnx.with_suffix(".onnx.json"), int8, int8.with_suffix(".onnx.json"), calibration_path(weights)]


def stripped(src: Path, dst: Path) -> None:
    """``src`` without its optimizer's state at ``dst`` (a stripped checkpoint is copied as
    it is: ``strip_optimizer`` writes another file each time)."""
    import torch
    from ultralytics.utils.torch_utils import strip_optimizer

    try:
        ckpt = torch.load(src, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds on a file that is not a checkpoint
        raise MllaError(f"--weights {src}: not a checkpoint ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise MllaError(f"--weights {src}: not an ultralytics checkpoint (no model)")
    if ckpt.get("optimizer") is None and ckpt.get("ema") is None:
        shutil.copyfile(src, dst)
    else:
        strip_optimizer(str(src), str(dst))


def campaign_overlay(weights: Path) -> str:
    """configs/paper_yolo.yaml with ``detector.yolo_weights`` the candidate's ``weights``."""
    overlay = yaml.safe_load(CAMPAIGN.read_text())
    overlay["detector"]["yolo_weights"] = str(weights.resolve())
    return (f"# The YOLO campaign ({CAMPAIGN.relative_to(ROOT)}) with a candidate's weights: scripts/ship_detector.py stage\n"
            + yaml.safe_dump(overlay, sort_keys=False))


def stage(src: Path, out: Path, val: Path | None, boxes: Path | None, force: bool) -> None:
    """The candidate folder of the module doc."""
    from calibrate_detector import main as calibrate
    from export_detector import export, int8_images, quantize

    if not src.is_file():
        raise MllaError(f"--weights {src}: no such file")
    figures = [val / name for name in FIGURES] if val is not None else []
    missing = [str(f) for f in figures if not f.is_file()]
    if missing:
        raise MllaError(f"--val {val}: no {', '.join(missing)}")
    with atomic_directory(out, force=force) as tmp:
        weights = tmp / WEIGHTS.name
        stripped(src, weights)
        quantize(export(weights), int8_images())
        argv = ["--weights", str(weights)] + (["--boxes", str(boxes)] if boxes is not None else [])
        (tmp / "calibration.md").write_text(calibrate(argv))
        for f in figures:
            shutil.copyfile(f, tmp / f.name)
        (tmp / "campaign.yaml").write_text(campaign_overlay(out / WEIGHTS.name))  # the path it will have
    runs = [f"mlla montecarlo --config {out}/campaign.yaml {CAMPAIGN_ARGS} --first-seed {s} --out {out}/c{s}" for s in (70, 75)]
    print(f"{out}: the candidate; its campaigns (the shipped weights' with configs/paper_yolo.yaml):\n  "
          + "\n  ".join(runs) + f"\nthen: python scripts/ship_detector.py ship --candidate {out} --a SHIPPED_70 "
          f"SHIPPED_75 --b {out}/c70 {out}/c75")


def check_candidate(cand: Path) -> Path:
    """The candidate's weights, when its exports and calibration are stamped with them."""
    weights = cand / WEIGHTS.name
    files = shipped_files(weights) + [cand / "calibration.md"]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise MllaError(f"--candidate {cand}: no {', '.join(missing)} (write it with `ship_detector.py stage`)")
    sha = sha256_of(weights)
    for stamp in (files[2], files[4], files[5]):
        try:
            source = json.loads(stamp.read_text())["source_sha256"]
        except (ValueError, KeyError, TypeError):
            raise MllaError(f"{stamp}: no source_sha256") from None
        if source != sha:
            raise MllaError(f"{stamp}: stamped for other weights ({source[:12]}), not {weights.name} ({sha[:12]})")
    return weights


def campaign_weights(dirs: list[Path], package: Path) -> tuple[list[Path], dict]:
    """The weights each campaign ran (no ``detector.yolo_weights``: the shipped ``package``)
    and their configuration without them (one for all, else MllaError)."""
    ran, rest = [], None
    for d in dirs:
        with open_results(d) as store:
            cfg = json.loads(store.meta.config_json)
        det = cfg["detector"]
        if det["source"] != "yolo":
            raise MllaError(f"{d}: a campaign of detector.source {det['source']}, not yolo")
        named = det.pop("yolo_weights")
        ran.append(Path(named) if named else package)
        if rest is not None and cfg != rest:
            keys = sorted(set(cfg) ^ set(rest) | {s for s in set(cfg) & set(rest) if cfg[s] != rest[s]})
            raise MllaError(f"{d}: configured otherwise than {dirs[0]} beyond the weights (in {', '.join(keys)})")
        rest = cfg
    return ran, rest or {}


def verdict(rows: list[PairedRow], min_seeds: int) -> str | None:
    """Why the rule does not hold, or None."""
    for r in rows:
        if len(r.seeds) < min_seeds:
            return f"{r.estimator}: {len(r.seeds)} paired seeds, the rule needs {min_seeds}"
        if r.diff_mean > 0:
            return (f"{r.estimator}: {r.diff_mean:+.3f} +- {r.diff_se:.3f} m against the shipped weights "
                    f"(better in {r.n_better} of {len(r.seeds)})")
    return None


def ship(cand: Path, a: list[Path], b: list[Path], min_seeds: int, package: Path = WEIGHTS,
         doc: Path = ROOT / "docs" / "detector.md") -> int:
    """The ``ship`` step of the module doc; 0 when shipped, 1 when the rule does not hold."""
    weights = check_candidate(cand)
    ran_a, config_a = campaign_weights(a, package)
    ran_b, config_b = campaign_weights(b, package)
    if config_a != config_b:
        raise MllaError(f"{b[0]}: configured otherwise than {a[0]} beyond the weights")
    shipped_sha = sha256_of(package)
    for d, w in zip(a, ran_a):
        if not w.is_file() or sha256_of(w) != shipped_sha:
            raise MllaError(f"{d}: ran {w}, not the shipped weights ({package})")
    for d, w in zip(b, ran_b):
        if w.resolve() != weights.resolve():
            raise MllaError(f"{d}: ran {w}, not the candidate's {weights}")
    rows = paired(a, b)
    print(paired_table(rows, ", ".join(map(str, a)), ", ".join(map(str, b))), end="")
    why = verdict(rows, min_seeds)
    if why is not None:
        print(f"not shipped: {why}")
        return 1
    pairs = list(zip(shipped_files(weights), shipped_files(package)))
    for src, dst in pairs:
        shutil.copyfile(src, dst.with_name(f".{dst.name}.shipping"))
    for _, dst in pairs:  # the slow copies are done: the set changes in a moment
        os.replace(dst.with_name(f".{dst.name}.shipping"), dst)
    for name, shipped_name in FIGURES.items():
        if (cand / name).is_file():
            shutil.copyfile(cand / name, doc.parent / "detector" / shipped_name)
    replace_section(SECTION, (cand / "calibration.md").read_text(), doc)
    print(f"shipped {weights} ({sha256_of(package)[:12]}) with its exports and calibration into {package.parent}; "
          f"{doc.name}'s \"{SECTION}\" replaced; its rounds row and shipped-weights section are for you to write")
    return 0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="step", required=True)
    st = sub.add_parser("stage", help="the candidate folder: weights, exports, calibration, campaign overlay")
    st.add_argument("--weights", type=Path, required=True, help="the round's checkpoint (its best.pt)")
    st.add_argument("--out", type=Path, required=True, help="the candidate folder")
    st.add_argument("--val", type=Path, help="train_detector.py's val_new folder: its PR curve and confusion matrix")
    st.add_argument("--boxes", type=Path, help="calibrate_detector.py's --boxes: the held-out boxes kept")
    st.add_argument("--force", action="store_true", help="replace an existing --out")
    sh = sub.add_parser("ship", help="into the package, when the campaigns say so")
    sh.add_argument("--candidate", type=Path, required=True)
    sh.add_argument("--a", type=Path, nargs="+", required=True, help="the shipped weights' campaigns")
    sh.add_argument("--b", type=Path, nargs="+", required=True, help="the candidate's campaigns")
    sh.add_argument("--min-seeds", type=int, default=MIN_SEEDS)
    args = ap.parse_args(argv)
    try:
        if args.step == "stage":
            stage(args.weights, args.out, args.val, args.boxes, args.force)
        else:
            sys.exit(ship(args.candidate, args.a, args.b, args.min_seeds))
    except MllaError as exc:
        print(f"ship_detector.py: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
