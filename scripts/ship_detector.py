"""Ship a training round's weights by the campaign rule of docs/detector.md, in two steps:

    .venv/bin/python scripts/ship_detector.py stage --weights RUN/best.pt --out CAND --val RUN/val_new
        [--boxes FILE.npz] [--workers 2] [--force]
    (the two YOLO campaigns it prints, about 20 minutes on the 2 cores)
    .venv/bin/python scripts/ship_detector.py ship --candidate CAND --a SHIPPED_70 SHIPPED_75 --b CAND_c70 CAND_c75

``stage`` writes the candidate folder, which appears only complete (``--force`` replaces one):
the weights without their optimizer's state (``NAME.pt``: ultralytics' ``strip_optimizer``; a
finished round's best.pt already is, and is copied as it is), their ONNX export and its 8-bit
copy (``export_detector.py``), their calibration on the held-out seeds below the sky
(``calibrate_detector.py``; ``--boxes`` keeps its held-out boxes for a second stage of the same
weights file: of a stripped checkpoint, since stripping writes another file each time;
``calibration.md``, its section of docs/detector.md), ``campaign.yaml`` (the YOLO campaign,
configs/paper_yolo.yaml, with ``detector.yolo_weights`` the candidate's) and the validation
figures of ``--val``; then it prints the campaigns' commands (their results beside the
folder, not in it).

``ship`` copies the candidate into the package only when the rule holds: ekf+mlla's and
graph+mlla-absolute's mean paired RMSE difference B - A (``mlla compare``) at or below 0, each
over at least ``--min-seeds`` seeds (ten: five seeds resolve about 0.03 m); every campaign
the YOLO campaign beyond its weights; A's runs having read the shipped weights, exported model
and calibration as they are now, B's the candidate's, by the SHA-256 each campaign records
(``eval.store``'s ``inputs_json``: a campaign of before a ship, or of other bytes in the same
file, does not count); and the candidate's exports and calibration stamped with its weights.
It exits 1 when the rule does not hold, 2 on bad input or a file it cannot read or write,
the package untouched in both cases up to the swap: the package's weights folder is written
whole beside it and swapped in by two renames, so that the weights, exports and calibration
change together; the figures and docs/detector.md's "Held-out frames" follow it (checked
writable before it). The rounds table's row and the section on the shipped weights are the
round's account, written by hand.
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
from mlla_graph.config import config_from_dict, config_to_dict, load_config  # noqa: E402
from mlla_graph.data.atomic import atomic_directory  # noqa: E402
from mlla_graph.detect.calibration import calibration_path, detector_files, load_calibration  # noqa: E402
from mlla_graph.detect.yolo import WEIGHTS, sha256_of  # noqa: E402
from mlla_graph.eval.compare import PairedRow, paired, paired_table  # noqa: E402
from mlla_graph.eval.store import inputs_of, open_results  # noqa: E402

CAMPAIGN = ROOT / "configs" / "paper_yolo.yaml"
FIGURES = {"BoxPR_curve.png": "shipped_pr_curve.png", "confusion_matrix_normalized.png": "shipped_confusion_matrix.png"}
SECTION = "Held-out frames"
MIN_SEEDS = 10
RULE_ESTIMATORS = ("ekf+mlla", "graph+mlla-absolute")
# The campaign of docs/detector.md's rule, per half of the ten seeds.
CAMPAIGN_ARGS = f"--runs 5 --estimators {' '.join(RULE_ESTIMATORS)} --no-crb --workers 2"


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


def stage(src: Path, out: Path, val: Path, boxes: Path | None, force: bool, workers: int = 1) -> None:
    """The candidate folder of the module doc."""
    from calibrate_detector import main as calibrate
    from export_detector import export, int8_images, quantize

    if not src.is_file():
        raise MllaError(f"--weights {src}: no such file")
    missing = [name for name in FIGURES if not (val / name).is_file()]
    if missing:
        raise MllaError(f"--val {val}: no {', '.join(missing)}")
    if boxes is not None and (boxes.is_dir() or not boxes.parent.is_dir()):
        raise MllaError(f"--boxes {boxes}: not a file in an existing folder")
    with atomic_directory(out, force=force) as tmp:
        weights = tmp / WEIGHTS.name
        stripped(src, weights)
        quantize(export(weights), int8_images())
        argv = ["--weights", str(weights), "--workers", str(workers)] + (["--boxes", str(boxes)] if boxes is not None else [])
        try:
            (tmp / "calibration.md").write_text(calibrate(argv))
        except SystemExit as exc:  # its own argument errors, printed above
            raise MllaError(f"calibrate_detector.py {' '.join(argv)}: refused (exit {exc.code})") from None
        for name in FIGURES:
            shutil.copyfile(val / name, tmp / name)
        (tmp / "campaign.yaml").write_text(campaign_overlay(out / WEIGHTS.name))  # the path it will have
    runs = [f"mlla montecarlo --config {out}/campaign.yaml {CAMPAIGN_ARGS} --first-seed {s} --out {out}_c{s}" for s in (70, 75)]
    print(f"{out}: the candidate; its campaigns (the shipped weights' with configs/paper_yolo.yaml):\n  "
          + "\n  ".join(runs) + f"\nthen: python scripts/ship_detector.py ship --candidate {out} --a SHIPPED_70 "
          f"SHIPPED_75 --b {out}_c70 {out}_c75")


def check_candidate(cand: Path) -> Path:
    """The candidate's weights, when its exports and calibration are stamped with them and
    the calibration is of the YOLO campaign's inference width and input."""
    weights = cand / WEIGHTS.name
    files = shipped_files(weights) + [cand / "calibration.md"] + [cand / name for name in FIGURES]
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
            raise MllaError(f"{stamp}: stamped for other weights ({str(source)[:12]}), not {weights.name} ({sha[:12]})")
    det = load_config(CAMPAIGN).detector
    if load_calibration(weights, det.yolo_imgsz, det.yolo_skip_sky) is None:  # the campaign would run without it
        raise MllaError(f"{files[5]}: not fitted at the YOLO campaign's width {det.yolo_imgsz} px "
                        + ("below the sky" if det.yolo_skip_sky else "on the whole frame"))
    return weights


def check_campaign(d: Path, weights: Path, whose: str) -> None:
    """MllaError unless the campaign in ``d`` is the YOLO campaign (configs/paper_yolo.yaml
    beyond ``detector.yolo_weights``) and its runs read the files of ``weights`` as they are
    now: the weights, the exported model and the calibration beside them, by SHA-256."""
    with open_results(d) as store:
        meta = store.meta
    if meta.sweep_param:
        raise MllaError(f"{d}: a sweep of {meta.sweep_param}, not the YOLO campaign")
    if meta.inputs_json is None:
        raise MllaError(f"{d}: written before campaigns recorded the files their runs read; rerun it")
    try:
        spec = json.loads(meta.config_json)
        spec["detector"]["yolo_weights"] = None
    except (ValueError, KeyError, TypeError):
        raise MllaError(f"{d}: its config_json names no detector") from None
    cfg, campaign = config_from_dict(spec, str(d)), load_config(CAMPAIGN)
    if cfg != campaign:
        expected = config_to_dict(campaign)
        sections = sorted(k for k, v in config_to_dict(cfg).items() if expected[k] != v)
        raise MllaError(f"{d}: not the YOLO campaign ({CAMPAIGN.name}) beyond the weights: its {', '.join(sections)} differ")
    as_run = cfg.model_copy(update={"detector": cfg.detector.model_copy(update={"yolo_weights": str(weights)})})
    recorded, now = inputs_of(d, meta.inputs_json), detector_files(as_run)
    if recorded != now:
        other = ", ".join(k for k in sorted(set(recorded) | set(now)) if recorded.get(k) != now.get(k))
        raise MllaError(f"{d}: its runs read other files than {whose} ({weights}): {other}")


def verdict(rows: list[PairedRow], min_seeds: int) -> str | None:
    """Why the rule does not hold over ``rows`` (of RULE_ESTIMATORS: other estimators the
    campaigns hold are not judged), or None."""
    missing = [e for e in RULE_ESTIMATORS if e not in {r.estimator for r in rows}]
    if missing:
        return f"no {', '.join(missing)} on both sides (the rule judges {' and '.join(RULE_ESTIMATORS)})"
    for r in (r for r in rows if r.estimator in RULE_ESTIMATORS):
        if len(r.seeds) < min_seeds:
            return f"{r.estimator}: {len(r.seeds)} paired seeds, the rule needs {min_seeds}"
        if not r.diff_mean <= 0:  # NaN too
            return (f"{r.estimator}: {r.diff_mean:+.3f} +- {r.diff_se:.3f} m against the shipped weights "
                    f"(better in {r.n_better} of {len(r.seeds)})")
    return None


def replace_folder(folder: Path, files: list[tuple[Path, Path]]) -> None:
    """``folder`` with the ``(source, name in folder)`` files put in: written whole beside it
    and swapped in by two renames (between them, for an instant, no folder: the detector
    fails loudly rather than running weights with another's calibration; a failed second
    rename puts the old folder back)."""
    new, old = folder.with_name(f".{folder.name}.shipping"), folder.with_name(f".{folder.name}.shipped")
    for f in (new, old):
        if f.exists():
            raise MllaError(f"{f}: left by an interrupted ship; look, then remove it")
    try:
        shutil.copytree(folder, new)
        for src, dst in files:
            shutil.copyfile(src, new / dst.name)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    os.rename(folder, old)
    try:
        os.rename(new, folder)
    except BaseException:
        os.rename(old, folder)
        shutil.rmtree(new, ignore_errors=True)
        raise
    shutil.rmtree(old)


def ship(cand: Path, a: list[Path], b: list[Path], min_seeds: int = MIN_SEEDS, package: Path = WEIGHTS,
         doc: Path = ROOT / "docs" / "detector.md") -> int:
    """The ``ship`` step of the module doc; 0 when shipped, 1 when the rule does not hold."""
    if min_seeds < MIN_SEEDS:
        raise MllaError(f"--min-seeds {min_seeds}: the rule needs at least {MIN_SEEDS}")
    weights = check_candidate(cand)
    for d in a:
        check_campaign(d, package, "the shipped weights")
    for d in b:
        check_campaign(d, weights, "the candidate's")
    figures = doc.parent / "detector"
    if not doc.is_file() or not figures.is_dir():
        raise MllaError(f"{doc}: no such document beside a folder {figures.name}/")
    rows = paired(a, b)
    print(paired_table(rows, ", ".join(map(str, a)), ", ".join(map(str, b))), end="")
    why = verdict(rows, min_seeds)
    if why is not None:
        print(f"not shipped: {why}")
        return 1
    replace_folder(package.parent, list(zip(shipped_files(weights), shipped_files(package))))
    for name, shipped_name in FIGURES.items():
        shutil.copyfile(cand / name, figures / shipped_name)
    replace_section(SECTION, (cand / "calibration.md").read_text(), doc)
    print(f"shipped {weights} ({sha256_of(package)[:12]}) with its exports and calibration into {package.parent}; "
          f"{doc.name}'s \"{SECTION}\" and figures replaced; its rounds row and shipped-weights section are for you to write")
    return 0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="step", required=True)
    st = sub.add_parser("stage", help="the candidate folder: weights, exports, calibration, campaign overlay")
    st.add_argument("--weights", type=Path, required=True, help="the round's checkpoint (its best.pt)")
    st.add_argument("--out", type=Path, required=True, help="the candidate folder")
    st.add_argument("--val", type=Path, required=True,
                    help="train_detector.py's val_new folder (or a device round's $OUT): its PR curve and confusion matrix")
    st.add_argument("--boxes", type=Path, help="calibrate_detector.py's --boxes: the held-out boxes kept")
    st.add_argument("--force", action="store_true", help="replace an existing --out")
    st.add_argument("--workers", type=int, default=1, help="calibrate_detector.py's processes rendering the held-out seeds")
    sh = sub.add_parser("ship", help="into the package, when the campaigns say so")
    sh.add_argument("--candidate", type=Path, required=True)
    sh.add_argument("--a", type=Path, nargs="+", required=True, help="the shipped weights' campaigns")
    sh.add_argument("--b", type=Path, nargs="+", required=True, help="the candidate's campaigns")
    sh.add_argument("--min-seeds", type=int, default=MIN_SEEDS, help=f"paired seeds the rule needs (at least {MIN_SEEDS})")
    args = ap.parse_args(argv)
    try:
        if args.step == "stage":
            stage(args.weights, args.out, args.val, args.boxes, args.force, args.workers)
        else:
            sys.exit(ship(args.candidate, args.a, args.b, args.min_seeds))
    except (MllaError, OSError) as exc:  # OSError: a file that cannot be read or written
        print(f"ship_detector.py: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
