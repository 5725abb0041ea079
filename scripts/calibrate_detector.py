"""Fit the detector's confidence calibration on held-out rendered frames and report what it
finds there:

    .venv/bin/python scripts/calibrate_detector.py [--seeds 64-67] [--every 60] [--weights PATH] [--conf 0.05]

Renders every ``every``-th frame of each seed's paper traverse under the configuration's
sun, runs the detector (``YoloDetector`` at confidence ``conf``, below the matcher's use so
that the calibration sees weak boxes too), names each box's true landmark from the instance
buffer (``sim.rendered.with_true_ids``), fits P(true | class, confidence, range)
(``detect.calibration``; a box is true when it names a landmark of its own class) and
writes it beside the weights. Prints the recall of the labels (``sim.labels``) within 30 m
and the share of true boxes per confidence band, and replaces the section "## Held-out
frames" of docs/detector.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from benchlib import ROOT, replace_section  # noqa: E402
from detector_data import seed_range  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.detect.calibration import calibration_path, fit_calibration  # noqa: E402
from mlla_graph.detect.yolo import WEIGHTS, YoloDetector, sha256_of  # noqa: E402
from mlla_graph.geometry import quat_to_matrix  # noqa: E402
from mlla_graph.random_streams import spawn_streams  # noqa: E402
from mlla_graph.sim.labels import image_labels  # noqa: E402
from mlla_graph.sim.render import Renderer  # noqa: E402
from mlla_graph.sim.rendered import ANY_PIXELS, label_ranges, labels_found, with_true_ids  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402

NEAR_M = 30.0


def held_out_boxes(seeds: list[int], every: int, weights: Path, conf: float) -> dict[str, np.ndarray]:
    """Per YOLO box on the frames: class, confidence, range, true (right landmark and class);
    per label: within NEAR_M of the camera, found (a box of its class at IoU >= 0.5)."""
    cfg = Config()
    out: dict[str, list] = {k: [] for k in ("cls", "conf", "range", "true", "near", "found")}
    for seed in seeds:
        sim = simulate(cfg, seed)
        ds, rng = sim.dataset, spawn_streams(seed)["render"]
        renderer, lm = Renderer(sim.scene, ds.camera, cfg.render, rng), sim.scene.landmarks
        det = YoloDetector(ds.camera, ds.stereo, weights, conf)
        row_of = {int(i): k for k, i in enumerate(lm.id)}
        gt = ds.groundtruth
        for k in range(0, len(ds.frames), every):
            j = int(np.argmin(np.abs(gt.t_s - ds.frames[k].t_s)))
            img = renderer.render(quat_to_matrix(gt.q_BtoG[j]), gt.p_BinG_m[j], rng)
            shown = image_labels(img, lm, cfg.render.sun_elevation_deg, ANY_PIXELS)
            frame = with_true_ids(det.detect(ds.frames[k].t_s, img.image, img.depth_m, rng), shown.id, shown.box_px, cfg.detector.truth_iou)
            for d in frame.detections:
                out["cls"].append(int(d.cls))
                out["conf"].append(d.confidence)
                out["range"].append(d.range_m)
                out["true"].append(d.true_id >= 0 and int(lm.cls[row_of[d.true_id]]) == int(d.cls))
            labels = image_labels(img, lm, cfg.render.sun_elevation_deg)
            out["near"].extend(label_ranges(labels, lm, img.p_CinG_m) < NEAR_M)
            out["found"].extend(labels_found(labels, frame))
    return {k: np.array(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=seed_range, default=seed_range("64-67"))
    ap.add_argument("--every", type=int, default=60)
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--conf", type=float, default=0.05)
    args = ap.parse_args()
    b = held_out_boxes(args.seeds, args.every, args.weights, args.conf)
    calib = fit_calibration(b["cls"], b["conf"], b["range"], b["true"])
    calibration_path(args.weights).write_text(calib.to_json(sha256_of(args.weights)))
    near = b["near"]
    recall = b["found"][near].mean() if near.any() else float("nan")
    bands = [0.05, 0.1, 0.25, 0.5, 0.75, 1.0]
    rows = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        m = (b["conf"] >= lo) & (b["conf"] < hi)
        p = calib.probability(b["cls"][m], b["conf"][m], b["range"][m]).mean() if m.any() else float("nan")
        rows.append(f"| {lo:g}-{hi:g} | {int(m.sum())} | {b['true'][m].mean() if m.any() else float('nan'):.3f} | {p:.3f} |")
    seeds = f"{args.seeds[0]}-{args.seeds[-1]}" if args.seeds == list(range(args.seeds[0], args.seeds[-1] + 1)) else args.seeds
    body = (f"Command: `python scripts/calibrate_detector.py --seeds {seeds} --every {args.every} --conf {args.conf:g}` "
            f"(weights `{args.weights.name}`). Held-out seeds, the paper's sun, {len(b['cls'])} boxes at confidence >= "
            f"{args.conf:g}. Labels within {NEAR_M:g} m found (a box of their class at IoU >= 0.5): "
            f"**{recall:.3f}** of {int(near.sum())}; all labels: {b['found'].mean():.3f} of {len(near)}.\n\n"
            "Calibration (`NAME.calibration.json`, per class P = expit(a + b logit(conf) + c ln(range / 10 m))): "
            + "; ".join(f"{c}: a {w[0]:.2f}, b {w[1]:.2f}, c {w[2]:.2f} ({n} boxes)"
                        for c, w, n in zip(("rimmed", "flat", "rock"), calib.weights, calib.n_boxes))
            + ".\n\n| confidence | boxes | true share | mean calibrated P |\n|---|---|---|---|\n" + "\n".join(rows) + "\n")
    print(body)
    replace_section("Held-out frames", body, ROOT / "docs" / "detector.md")


if __name__ == "__main__":
    main()
