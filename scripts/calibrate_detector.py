"""Fit the detector's confidence calibration on held-out rendered frames and report what it
finds there:

    .venv/bin/python scripts/calibrate_detector.py [--seeds 56-67] [--every 20] [--weights PATH] [--conf 0.05]
        [--box-conf 0.25] [--imgsz 768] [--source yolo|labels] [--out PATH] [--boxes FILE.npz]
        [--skip-sky | --no-skip-sky] [--lateral-per-axis] [--conf-bands] [--backend auto|onnxruntime|onnxruntime-int8|pytorch]
        [--workers N]

Renders every ``every``-th frame of each seed's paper traverse under the configuration's
sun, runs the detector (``--source yolo``: ``YoloDetector`` at confidence ``conf`` and the inference width
``imgsz``, ``detector.yolo_imgsz``'s default unless told, which the calibration is stamped with; below the matcher's use so
that the calibration sees weak boxes too; ``--source labels``: every label of the frame as
a box, the bound of a detector of these labels, ``detector.source: labels``), names each box's true landmark from the instance
buffer (``sim.rendered.frame_detector``), fits P(true | class, confidence, range)
(``detect.calibration``; a box is true when it names a landmark of its own class) and the
noise of the true boxes beyond the stated measurement model (``BoxNoise``: against the
landmark's true position in the camera at the true pose, the range error along the box's
bearing, the errors across it horizontally and vertically (``measurement.across_axes``), and
the size against the landmark's apparent size), and
writes both beside the weights; the box noise from the true boxes at ``box-conf`` and
above, the matcher's operating point, its gates widened by the runs' map error. Each sampled frame is rendered a second time
``PAIR_DT_S`` later (the estimators' match interval with YOLO, configs/paper_yolo.yaml):
the true boxes of one landmark in both give the share of a detection's range and lateral
error that its landmark's sightings have in common (``BoxNoise.shared_range``,
``shared_lateral``: ``fit_shared``). The boxes at ``box-conf`` and above that name a
landmark of any class give the class confusion (``fit_class_confusion``). Prints the recall of the labels (``sim.labels``)
within 30 m and the share of true boxes per confidence band, and, when it writes the shipped
file (beside the shipped weights, or ``LABELS_CALIBRATION`` for the labels), replaces the
section "## Held-out frames" (for the labels "## Held-out frames: every label as a box") of
docs/detector.md. ``--out`` writes the calibration elsewhere. ``--boxes FILE.npz`` keeps the
held-out boxes and their errors (20-odd minutes of rendering and detection): written when
the file is absent, read instead of rendering when it holds the boxes of the same seeds,
frames, detector (with its ``truth_iou``) and box confidence (a change of the fit alone needs
no new boxes).
``--lateral-per-axis`` fits the boxes' lateral sigma on each axis across the ray
(``BoxNoise.lateral_vertical``) instead of one for both (docs/detector.md, "across the ray,
per axis": measured, not the default). ``--conf-bands`` fits the box noise's factors per
confidence band on the true boxes at every confidence (``BoxNoise.conf_scale``,
``fit_conf_scale``; docs/detector.md, "by confidence": measured, not the default).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import zipfile
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import replace
from functools import partial
from multiprocessing import get_context
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from benchlib import ROOT, replace_section  # noqa: E402
from detector_data import seed_range  # noqa: E402

from mlla_graph.config import Config  # noqa: E402
from mlla_graph.detect.box_noise import CONF_EDGES, conf_band, fit_box_noise, fit_conf_scale, fit_partial_view, fit_shared  # noqa: E402
from mlla_graph.detect.calibration import (  # noqa: E402
    LABELS_CALIBRATION,
    LABELS_SOURCE,
    calibration_path,
    fit_calibration,
    fit_class_confusion,
)
from mlla_graph.detect.yolo import BACKENDS, IMGSZ, SKIP_SKY, WEIGHTS, chosen_model, sha256_of  # noqa: E402
from mlla_graph.geometry import quat_to_matrix  # noqa: E402
from mlla_graph.mlla import Matcher  # noqa: E402
from mlla_graph.mlla.measurement import across_axes, stereo_observations  # noqa: E402
from mlla_graph.random_streams import spawn_streams  # noqa: E402
from mlla_graph.sections.sim import DetectorConfig  # noqa: E402
from mlla_graph.sim.labels import image_labels  # noqa: E402
from mlla_graph.sim.render import Renderer  # noqa: E402
from mlla_graph.sim.rendered import LABEL_CONFIDENCE, frame_detector, label_ranges, labels_found  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402
from mlla_graph.types import Frame  # noqa: E402

NEAR_M = 30.0
HEIGHT_BANDS_PX = (0.0, 6.0, 10.0, 20.0, np.inf)  # the label heights the found labels are counted in [px]
LABEL_KEYS = ("near", "found", "label_cls", "label_h")  # per label of the frames
PAIR_DT_S = 1.0  # the second rendering of a sampled frame, this much later [s]

BOX_KEYS = ("box_cls", "size", "range_err", "sigma_r", "lateral_hv", "sigma_lat", "size_err", "var_rel")
PAIR_KEYS = ("size", "range_err", "sigma_r", "lateral_hv", "sigma_lat")
HELD_OUT_KEYS = ("cls", "conf", "range", "true", "named", *LABEL_KEYS, "box_conf", *BOX_KEYS, "pair_cls",
                 *(f"pair_{k}" for k in PAIR_KEYS), "map_var")  # held_out_boxes' arrays


def _box_errors(frame, matcher: Matcher, rows: list[int], R_CtoG: np.ndarray, p_CinG: np.ndarray) -> dict[str, np.ndarray]:
    """The true boxes' errors against their landmarks' true positions (module doc), for
    ``detect.box_noise.fit_box_noise``; ``rows``: each box's landmark row."""
    cols = frame.columns
    obs = stereo_observations(matcher.camera.box_centre_px(cols.bbox_px), cols.range_m, matcher.camera, matcher.stereo)
    p_true_C = (matcher.landmarks_map.position_m[rows] - p_CinG) @ R_CtoG
    along = np.einsum("ij,ij->i", p_true_C, obs.bearing_C)
    lateral_C = along[:, None] * obs.bearing_C - p_true_C  # the box's point less the landmark's, across the ray
    lateral_hv = np.column_stack([np.einsum("ij,ij->i", lateral_C, a) for a in across_axes(obs.bearing_C)])
    s_det, var_rel = matcher.detected_sizes(cols, obs)
    return {"box_cls": cols.cls, "size": cols.size_m * obs.range_m / cols.range_m, "range_err": obs.range_m - along,
            "sigma_r": obs.sigma_range_m, "lateral_hv": lateral_hv, "sigma_lat": obs.sigma_lateral_m,
            "size_err": s_det / matcher.apparent_size(np.array(rows), p_CinG) - 1.0, "var_rel": var_rel}


def held_out_boxes(seeds: list[int], every: int, detector: DetectorConfig, box_conf: float,
                   workers: int = 1) -> dict[str, np.ndarray]:
    """Per box of ``detector`` (its source, weights, confidence, width and backend) on the
    frames: class, confidence, range, true (right landmark and class),
    the class of the landmark it names (-1: none);
    per true box its errors (``_box_errors``); per label: within NEAR_M of the camera, found
    (a box of its class at IoU >= 0.5), its class and its box's height; per landmark with a true box at ``box_conf`` or
    more in a frame and in its second rendering PAIR_DT_S later: the pair's class and
    ``pair_*`` (2, n) errors of both boxes. The seeds are rendered in ``workers`` processes
    and joined in their order: the same arrays for any number."""
    out: dict[str, list] = {k: [] for k in HELD_OUT_KEYS}
    task = partial(_seed_boxes, every=every, detector=detector, box_conf=box_conf)
    # forkserver: the parent may have started OpenMP / OpenCV threads (ship_detector.py stage exports first)
    with ProcessPoolExecutor(workers, mp_context=get_context("forkserver")) if workers > 1 else nullcontext() as pool:
        for part in (pool.map(task, seeds) if pool is not None else map(task, seeds)):
            for k, v in part.items():
                out[k].extend(v)
    b = {k: np.array(v) for k, v in out.items()}
    for key in PAIR_KEYS:  # (n, 2, ...) as (2, n, ...): the earlier boxes, the later
        shape = (len(b["pair_cls"]), 2) + ((2,) if key == "lateral_hv" else ())
        b[f"pair_{key}"] = np.moveaxis(b[f"pair_{key}"].reshape(shape), 1, 0)
    return b


def _seed_boxes(seed: int, every: int, detector: DetectorConfig, box_conf: float) -> dict[str, list]:
    """``held_out_boxes``' lists of one seed's frames."""
    cfg = Config()
    out: dict[str, list] = {k: [] for k in HELD_OUT_KEYS}
    sim = simulate(cfg, seed)
    ds, rng = sim.dataset, spawn_streams(seed)["render"]
    renderer, lm = Renderer(sim.scene, ds.camera, cfg.render, rng), sim.scene.landmarks
    detect = frame_detector(detector, ds.camera, lm, cfg.render.sun_elevation_deg)
    truth = Matcher(lm, cfg, camera=ds.camera, stereo=ds.stereo)  # the true landmarks, the matcher's size model
    out["map_var"].append(float(np.trace(Matcher.for_run(ds, cfg).cov_map)) / 3.0)  # the run's map error per axis
    row_of = {int(i): k for k, i in enumerate(lm.id)}
    gt = ds.groundtruth

    def true_boxes(k: int):
        """Frame k rendered at the true pose: its image, detections, which are true, and
        the true boxes' errors (None without one)."""
        j = int(np.argmin(np.abs(gt.t_s - ds.frames[k].t_s)))
        R_BtoG = quat_to_matrix(gt.q_BtoG[j])
        img = renderer.render(R_BtoG, gt.p_BinG_m[j], rng)
        frame = detect(ds.frames[k].t_s, img, ds.stereo.measure_depth_map(img.depth_m, rng))
        true = [d.true_id >= 0 and int(lm.cls[row_of[d.true_id]]) == int(d.cls) for d in frame.detections]
        if not any(true):
            return img, frame, true, None, None
        kept = Frame(frame.t_s, tuple(d for d, t in zip(frame.detections, true) if t))
        R_CtoG, p_CinG = ds.camera.pose_in_G(R_BtoG, gt.p_BinG_m[j])
        return img, frame, true, kept, _box_errors(kept, truth, [row_of[d.true_id] for d in kept.detections], R_CtoG, p_CinG)

    t_frames = np.array([f.t_s for f in ds.frames])
    for k in range(0, len(ds.frames), every):
        img, frame, true, kept, errors = true_boxes(k)
        for d, t in zip(frame.detections, true):
            out["cls"].append(int(d.cls))
            out["conf"].append(d.confidence)
            out["range"].append(d.range_m)
            out["true"].append(t)
            out["named"].append(int(lm.cls[row_of[d.true_id]]) if d.true_id >= 0 else -1)
        if kept is not None:
            for key in BOX_KEYS:
                out[key].extend(errors[key].tolist())
            out["box_conf"].extend(d.confidence for d in kept.detections)
            k2 = int(np.argmin(np.abs(t_frames - (t_frames[k] + PAIR_DT_S))))
            kept2, errors2 = true_boxes(k2)[3:] if k2 != k else (None, None)
            if kept2 is not None and errors2 is not None:
                at = {d.true_id: i for i, d in enumerate(kept2.detections) if d.confidence >= box_conf}
                for i, d in enumerate(kept.detections):
                    if d.confidence >= box_conf and d.true_id in at:
                        out["pair_cls"].append(int(d.cls))
                        for key in PAIR_KEYS:
                            out[f"pair_{key}"].append((errors[key][i], errors2[key][at[d.true_id]]))
        labels = image_labels(img, lm, cfg.render.sun_elevation_deg)
        out["near"].extend(label_ranges(labels, lm, img.p_CinG_m) < NEAR_M)
        out["found"].extend(labels_found(labels, frame))
        out["label_cls"].extend(labels.cls.tolist())
        out["label_h"].extend((labels.box_px[:, 3] - labels.box_px[:, 1]).tolist())
    return out


def boxes_stamp(args: argparse.Namespace, detector: DetectorConfig) -> str:
    """What held-out boxes of this command are the boxes of: seeds, frames, box confidence,
    source and truth IoU, for YOLO its weights, confidence, width, backend and input."""
    return json.dumps({"seeds": args.seeds, "every": args.every, "box_conf": args.box_conf, "source": args.source,
                       "truth_iou": detector.truth_iou,
                       **({} if args.source == "labels" else {
                           "weights": sha256_of(args.weights), "conf": args.conf, "imgsz": args.imgsz, "backend": args.backend,
                           **({"skip_sky": True} if args.skip_sky else {})})}, sort_keys=True)


def _kept_boxes(path: Path, stamp: str, ap: argparse.ArgumentParser) -> dict[str, np.ndarray]:
    """The held-out boxes kept in ``path`` (``--boxes``) when they are the boxes of this
    command (``stamp``); an error otherwise."""
    try:
        with np.load(path) as f:
            b = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        ap.error(f"--boxes {path}: not a file of held-out boxes ({err})")
    if "stamp" not in b or str(b.pop("stamp")) != stamp:
        ap.error(f"--boxes {path}: the boxes of another command (seeds, frames, detector or box confidence); "
                 "remove it to render them again")
    if missing := [k for k in LABEL_KEYS if k not in b]:
        ap.error(f"--boxes {path}: written before the labels' {', '.join(missing)} were kept; remove it to render them again")
    return b


def found_by_height(b: dict[str, np.ndarray]) -> str:
    """A table of the share of the labels found per class and band of their box's height."""
    bands = list(zip(HEIGHT_BANDS_PX[:-1], HEIGHT_BANDS_PX[1:]))
    head = " | ".join(f"{lo:g}-{hi:g} px" if np.isfinite(hi) else f">= {lo:g} px" for lo, hi in bands)
    rows = []
    for c, name in enumerate(("rimmed", "flat", "rock")):
        cells = []
        for lo, hi in bands:
            m = (b["label_cls"] == c) & (b["label_h"] >= lo) & (b["label_h"] < hi)
            cells.append(f"{b['found'][m].mean():.2f} of {int(m.sum())}" if m.any() else "-")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return (f"| labels found, by the height of their box | {head} |\n|---|" + "---|" * len(bands) + "\n"
            + "\n".join(rows) + "\n")


def conf_band_table(boxes, b: dict[str, np.ndarray]) -> str:
    """The box noise's factors per confidence band (none: "")."""
    if boxes.conf_edges is None or boxes.conf_scale is None:
        return ""
    edges = boxes.conf_edges
    bands = [f"{lo:g}-{hi:g}" for lo, hi in zip(edges[:-1], edges[1:])]
    band = conf_band(edges, b["box_conf"])
    rows = [f"| {name} | " + " | ".join(f"{k[0]:.2f} / {k[1]:.2f} ({int(np.sum((band == i) & (b['box_cls'] == c)))})"
                                       for i, k in enumerate(boxes.conf_scale[:, c])) + " |"
            for c, name in enumerate(("rimmed", "flat", "rock"))]
    return ("\nThe extra range / lateral sigmas' factors per confidence band (`BoxNoise.conf_scale`, `fit_conf_scale`, on the "
            "true boxes at every confidence; in brackets the boxes of the band):\n\n"
            f"| class | {' | '.join(bands)} |\n|---|" + "---|" * len(bands) + "\n" + "\n".join(rows) + "\n")


def main(argv: list[str] | None = None) -> str:
    """The command of the module doc on ``argv``; returns the section it prints."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=seed_range, default=seed_range("56-67"),
                    help="held-out seeds (never trained on; the YOLO campaign runs 70-79): the data set's validation "
                         "seeds 64-67 and 56-63 (four seeds' fits of one model differ by up to 2x in a class's sigma)")
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--conf", type=float, default=0.05)
    ap.add_argument("--box-conf", type=float, default=0.25,
                    help="smallest confidence of the true boxes the box noise is fitted on (configs/paper_yolo.yaml's)")
    ap.add_argument("--imgsz", type=int, default=IMGSZ, help="the inference width [px] (detector.yolo_imgsz)")
    ap.add_argument("--backend", choices=BACKENDS, default="auto", help="the detector's backend (detector.yolo_backend) the "
                    "runs will use: the boxes differ between them")
    ap.add_argument("--source", choices=("yolo", "labels"), default="yolo",
                    help="the detector (detector.source): YOLO, or every label as a box (the weights, --conf, --imgsz "
                         "and --backend are then unused)")
    ap.add_argument("--out", type=Path, help="the calibration file (default: beside the weights; for the labels "
                                             "mlla_graph/detect/weights/labels.calibration.json)")
    ap.add_argument("--boxes", type=Path, help="the held-out boxes (.npz): written when absent, read when they are "
                                               "this command's (module doc)")
    ap.add_argument("--skip-sky", action=argparse.BooleanOptionalAction, default=SKIP_SKY,
                    help="the detector below the sky or on the whole frame (detector.yolo_skip_sky; default: its default)")
    ap.add_argument("--conf-bands", action="store_true",
                    help="the box noise's factors per confidence band, fitted on the true boxes at every confidence "
                         "(BoxNoise.conf_scale; not for the labels, which have one confidence)")
    ap.add_argument("--workers", type=int, default=1, help="processes rendering the seeds (the same boxes for any number)")
    ap.add_argument("--lateral-per-axis", action="store_true",
                    help="a lateral box sigma horizontally and one vertically across the ray (default: one for both)")
    args = ap.parse_args(argv)
    labels = args.source == "labels"
    if args.workers < 1:
        ap.error(f"--workers {args.workers}: at least 1")
    if labels and args.conf_bands:
        ap.error("--conf-bands: the labels as boxes have one confidence")
    detector = DetectorConfig(source=args.source, yolo_weights=str(args.weights), yolo_confidence=args.conf,
                              yolo_imgsz=args.imgsz, yolo_backend=args.backend, yolo_skip_sky=args.skip_sky)
    shipped = LABELS_CALIBRATION if labels else calibration_path(WEIGHTS)
    out = args.out or (LABELS_CALIBRATION if labels else calibration_path(args.weights))
    if not labels and out.resolve() == shipped and args.weights.resolve() != WEIGHTS:
        ap.error(f"--out {out}: the shipped weights' calibration, not {args.weights}'s")
    if not out.parent.is_dir():
        ap.error(f"--out {out}: no such folder")
    stamp = boxes_stamp(args, detector)
    b = _kept_boxes(args.boxes, stamp, ap) if args.boxes is not None and args.boxes.is_file() else None
    if b is None:
        b = held_out_boxes(args.seeds, args.every, detector, args.box_conf, args.workers)
        if args.boxes is not None:
            tmp = args.boxes.with_name(f".{args.boxes.name}.partial.npz")  # complete or absent
            np.savez_compressed(tmp, stamp=np.array(stamp), **b)
            os.replace(tmp, args.boxes)
    backend = "" if labels else chosen_model(args.weights, args.imgsz, args.backend)[1]
    used = b["box_conf"] >= args.box_conf
    boxes = fit_box_noise(*(b[k][used] for k in BOX_KEYS), map_var_m2=float(np.max(b["map_var"])),
                          per_axis=args.lateral_per_axis)
    shared_range, shared_lateral = fit_shared(b["pair_cls"], *(b[f"pair_{k}"] for k in PAIR_KEYS), boxes=boxes)
    partial_share, partial_offset = fit_partial_view(b["box_cls"][used], b["size"][used], b["size_err"][used],
                                                     b["lateral_hv"][used][:, 0], boxes)
    boxes = replace(boxes, shared_range=shared_range, shared_lateral=shared_lateral, partial_share=partial_share,
                    partial_offset=partial_offset)
    if args.conf_bands:
        scale = fit_conf_scale(b["box_cls"], b["box_conf"], *(b[k] for k in BOX_KEYS[1:6]), boxes=boxes,
                               map_var_m2=float(np.max(b["map_var"])))
        boxes = replace(boxes, conf_edges=np.array(CONF_EDGES), conf_scale=scale)
    named = (b["named"] >= 0) & (b["conf"] >= args.box_conf)
    confusion = fit_class_confusion(b["named"][named], b["cls"][named])
    calib = replace(fit_calibration(b["cls"], b["conf"], b["range"], b["true"]), boxes=boxes,
                    imgsz=args.imgsz, class_confusion=confusion, skip_sky=args.skip_sky and not labels)
    out.write_text(calib.to_json(LABELS_SOURCE if labels else sha256_of(args.weights)))
    near = b["near"]
    recall = b["found"][near].mean() if near.any() else float("nan")
    bands = [0.05, 0.1, 0.25, 0.5, 0.75, 1.0]
    rows = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        m = (b["conf"] >= lo) & (b["conf"] < hi)
        p = calib.probability(b["cls"][m], b["conf"][m], b["range"][m]).mean() if m.any() else float("nan")
        rows.append(f"| {lo:g}-{hi:g} | {int(m.sum())} | {b['true'][m].mean() if m.any() else float('nan'):.3f} | {p:.3f} |")
    seeds = f"{args.seeds[0]}-{args.seeds[-1]}" if args.seeds == list(range(args.seeds[0], args.seeds[-1] + 1)) else args.seeds
    what = (f"every label of the frame as a box at its label's box, confidence {LABEL_CONFIDENCE:g} (`detector.source: labels`)" if labels
            else f"weights `{args.weights.name}`, inference width {args.imgsz} px, backend {backend}, "
                 + ("below the sky" if args.skip_sky else "the whole frame"))
    options = (" --source labels" if labels else f" --conf {args.conf:g}") + f" --box-conf {args.box_conf:g}" + (
        "" if labels else f" --imgsz {args.imgsz}" + (f" --backend {args.backend}" if args.backend != "auto" else "")
        + ("" if args.skip_sky == SKIP_SKY else " --skip-sky" if args.skip_sky else " --no-skip-sky")) + (
        " --lateral-per-axis" if args.lateral_per_axis else "") + (" --conf-bands" if args.conf_bands else "")
    body = (f"Command: `python scripts/calibrate_detector.py --seeds {seeds} --every {args.every}{options}` "
            f"({what}). Held-out seeds, the paper's sun, {len(b['cls'])} boxes"
            + ("" if labels else f" at confidence >= {args.conf:g}")
            + f". Labels within {NEAR_M:g} m found (a box of their class at IoU >= 0.5): "
            f"**{recall:.3f}** of {int(near.sum())}; all labels: {b['found'].mean():.3f} of {len(near)}, by class and "
            "the height of their box in the frame (480 rows):\n\n" + found_by_height(b) + "\n"
            f"Calibration (`{out.name}`, per class P = expit(a + b logit(conf) + c ln(range / 10 m))): "
            + "; ".join(f"{c}: a {w[0]:.2f}, b {w[1]:.2f}, c {w[2]:.2f} ({n} boxes)"
                        for c, w, n in zip(("rimmed", "flat", "rock"), calib.weights, calib.n_boxes))
            + ".\n\n| confidence | boxes | true share | mean calibrated P |\n|---|---|---|---|\n" + "\n".join(rows) + "\n"
            + f"\nBox noise of the true boxes at confidence >= {args.box_conf:g} beyond the stated measurement model "
            "(`BoxNoise`, in units of the box size s; the matcher subtracts the range bias; boxes: the inliers of the fit, "
            f"whose gates the map error ({np.sqrt(np.max(b['map_var'])):.2f} m per axis) widens; "
            f"shared: the correlation of the whitened range and lateral errors of a landmark's true boxes {PAIR_DT_S:g} s "
            "apart, on the pairs of them; in part: the share of the true boxes over two size sigmas short of their "
            "landmark and the rms of their horizontal offset over the size they miss, `fit_partial_view`):"
            "\n\n| class | true boxes | range bias | range sigma | lateral sigma "
            + ("per axis" if boxes.lateral_vertical is None else "horizontal / vertical")
            + " | size sigma (relative) | pairs | shared range / lateral | in part: share / offset |"
            "\n|---|---|---|---|---|---|---|---|---|\n"
            + "\n".join(f"| {c} | {n} | {rb:+.3f} s | {rs:.3f} s | "
                        + (f"{la:.3f} s" if boxes.lateral_vertical is None else f"{la:.3f} / {lv:.3f} s")
                        + f" | {ss:.3f} | {npair} | {sr:.2f} / {sl:.2f} | {ps:.3f} / {po:.2f} |"
                        for c, n, rb, rs, la, lv, ss, npair, sr, sl, ps, po in zip(
                            ("rimmed", "flat", "rock"), boxes.n_boxes, boxes.range_bias, boxes.range_sigma, boxes.lateral,
                            boxes.across(np.arange(3))[1], boxes.size_sigma_rel,
                            np.bincount(b["pair_cls"].astype(int), minlength=3), shared_range, shared_lateral,
                            partial_share, partial_offset)) + "\n"
            + conf_band_table(boxes, b)
            + f"\nClass confusion at confidence >= {args.box_conf:g} (`class_confusion`, P(detected class | the class of "
            f"the landmark a box names), {int(named.sum())} boxes that name one; rows: the landmark's class):\n\n"
            "| landmark | as rimmed | as flat | as rock |\n|---|---|---|---|\n"
            + "\n".join(f"| {c} | " + " | ".join(f"{p:.3f}" for p in row) + " |"
                        for c, row in zip(("rimmed", "flat", "rock"), confusion)) + "\n")
    print(body)
    if out.resolve() == shipped:  # docs/detector.md describes the shipped calibrations
        replace_section("Held-out frames" + (": every label as a box" if labels else ""), body, ROOT / "docs" / "detector.md")
    return body


if __name__ == "__main__":
    main()
