"""The image detector's data set: rendered frames of simulated traverses, labelled with what
each image shows (``mlla_graph.sim.labels``), in the layout ultralytics reads:

    OUT/images/{train,val}/NAME.jpg, OUT/labels/{train,val}/NAME.txt, OUT/data.yaml,
    OUT/survival.json

A label line is ``class x_centre y_centre width height``, normalised by the image size; the
classes are ``LandmarkClass`` values. Each seed is its own world (terrain, craters, rocks,
traverse); the splits hold different seeds, so validation is on traverses never trained
on. A training seed sees the sun at its own elevation (5-15 deg) and azimuth (full circle),
drawn from the seed (``sun_of``); validation seeds keep the configuration's sun, the one the
estimators' rendered runs see. ``survival.json`` counts, per range band, the semantic
camera's true detections of the validation frames and how many of them are labels.

    .venv/bin/python scripts/detector_data.py --out DIR [--train-seeds 1001-1024] [--val-seeds 64-67] [--every 60]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import yaml

from mlla_graph.config import Config
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim.labels import LabelRule, Labels, image_labels
from mlla_graph.sim.render import Renderer
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import Frame, LandmarkClass

RANGE_BANDS_M = (0.0, 10.0, 20.0, 30.0, 50.0, 100.0, 150.0)
SUN_ELEVATION_DEG = (5.0, 15.0)


def sun_of(seed: int) -> tuple[float, float]:
    """A training seed's sun: elevation uniform in SUN_ELEVATION_DEG, azimuth in [0, 360) [deg]."""
    rng = np.random.default_rng([seed, 0x5E])
    return float(rng.uniform(*SUN_ELEVATION_DEG)), float(rng.uniform(0.0, 360.0))


def label_lines(labels: Labels, width_px: int, height_px: int) -> list[str]:
    """YOLO label lines of one frame's labels (module doc)."""
    b = labels.box_px
    return [f"{c} {0.5 * (x0 + x1) / width_px:.6f} {0.5 * (y0 + y1) / height_px:.6f} {(x1 - x0) / width_px:.6f} "
            f"{(y1 - y0) / height_px:.6f}" for c, (x0, y0, x1, y1) in zip(labels.cls.tolist(), b.tolist())]


def survival(frame: Frame, labels: Labels) -> np.ndarray:
    """Per range band (RANGE_BANDS_M): [semantic true detections, of them labels] (bands, 2)."""
    out = np.zeros((len(RANGE_BANDS_M) - 1, 2), dtype=int)
    ids = set(labels.id.tolist())
    for d in frame.detections:
        band = int(np.searchsorted(RANGE_BANDS_M, d.range_m, side="right")) - 1
        if d.true_id >= 0 and 0 <= band < len(out):
            out[band] += (1, d.true_id in ids)
    return out


def write_detector_set(cfg: Config, seeds: dict[str, Iterable[int]], every: int, out: str | Path,
                       rule: LabelRule = LabelRule(), vary_sun: Iterable[str] = ("train",)) -> dict[str, int]:
    """Every ``every``-th frame of each seed's traverse into split ``seeds`` keys under
    ``out`` (module doc); the splits in ``vary_sun`` get each seed's own sun. Returns the
    images per split."""
    out = Path(out)
    counts, kept = {}, np.zeros((len(RANGE_BANDS_M) - 1, 2), dtype=int)
    for split, split_seeds in seeds.items():
        for sub in ("images", "labels"):
            (out / sub / split).mkdir(parents=True, exist_ok=True)
        counts[split] = 0
        for seed in split_seeds:
            if split in vary_sun:
                el, az = sun_of(seed)
                cfg_s = cfg.model_copy(update={"render": cfg.render.model_copy(update={"sun_elevation_deg": el, "sun_azimuth_deg": az})})
            else:
                cfg_s = cfg
            sim = simulate(cfg_s, seed)
            ds, rng = sim.dataset, spawn_streams(seed)["render"]
            renderer, landmarks = Renderer(sim.scene, ds.camera, cfg_s.render, rng), sim.scene.landmarks
            gt = ds.groundtruth
            for k in range(0, len(ds.frames), every):
                j = int(np.argmin(np.abs(gt.t_s - ds.frames[k].t_s)))
                img = renderer.render(quat_to_matrix(gt.q_BtoG[j]), gt.p_BinG_m[j], rng)
                labels = image_labels(img, landmarks, cfg_s.render.sun_elevation_deg, rule)
                name = f"s{seed}_f{k:05d}"
                cv2.imwrite(str(out / "images" / split / f"{name}.jpg"), img.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
                lines = label_lines(labels, ds.camera.width_px, ds.camera.height_px)
                (out / "labels" / split / f"{name}.txt").write_text("".join(line + "\n" for line in lines))
                if split not in vary_sun:
                    kept += survival(ds.frames[k], labels)
                counts[split] += 1
    spec = {"path": str(out.resolve()), "train": "images/train", "val": "images/val",
            "names": {int(c): c.label for c in LandmarkClass}}
    (out / "data.yaml").write_text(yaml.safe_dump(spec))
    bands = [f"{a:g}-{b:g}" for a, b in zip(RANGE_BANDS_M[:-1], RANGE_BANDS_M[1:])]
    (out / "survival.json").write_text(json.dumps({"rule": rule.__dict__, "bands_m": bands, "semantic": kept[:, 0].tolist(),
                                                   "labelled": kept[:, 1].tolist()}, indent=1))
    return counts


def seed_range(text: str) -> list[int]:
    """'1001-1024' or '64,65,70' as a list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--train-seeds", type=seed_range, default=seed_range("1001-1024"))
    ap.add_argument("--val-seeds", type=seed_range, default=seed_range("64-67"))
    ap.add_argument("--every", type=int, default=60)
    args = ap.parse_args(argv)
    counts = write_detector_set(Config(), {"train": args.train_seeds, "val": args.val_seeds}, args.every, args.out)
    print(json.dumps(counts), file=sys.stderr)


if __name__ == "__main__":
    main()
