"""Training data for the image detector: rendered frames (``sim.render``) labelled with the
semantic camera's boxes of the same frames, in the YOLO layout that ultralytics reads:

    OUT/images/{train,val}/NAME.png, OUT/labels/{train,val}/NAME.txt, OUT/data.yaml

A label line is ``class x_centre y_centre width height``, normalised by the image size;
the classes are ``LandmarkClass`` values. Only the semantic camera's true detections
(``true_id >= 0``) label a frame, and of them only boxes at least ``min_width_px`` wide and
``min_height_px`` tall: a crater seen at a grazing angle is a sub-pixel sliver that no
image detector could find, and the paper scenario's frames hold up to ~400 boxes of which
most are such slivers (defaults 6 x 3 px: 4 x 2 px at a 512 px training size).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import yaml

from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim.render import Renderer
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import Frame, LandmarkClass


def yolo_labels(frame: Frame, camera: PinholeCamera, min_width_px: float, min_height_px: float) -> list[str]:
    """The label lines of a semantic-camera frame (module doc)."""
    w, h = float(camera.width_px), float(camera.height_px)
    lines = []
    for d in frame.detections:
        u0, v0, u1, v1 = d.bbox_px
        if d.true_id < 0 or u1 - u0 < min_width_px or v1 - v0 < min_height_px:
            continue
        lines.append(f"{int(d.cls)} {0.5 * (u0 + u1) / w:.6f} {0.5 * (v0 + v1) / h:.6f} {(u1 - u0) / w:.6f} {(v1 - v0) / h:.6f}")
    return lines


def write_training_set(
    cfg: Config, seeds: dict[str, Iterable[int]], every: int, out: str | Path,
    min_width_px: float = 6.0, min_height_px: float = 3.0,
) -> dict[str, int]:
    """Render every ``every``-th frame of each seed's simulated traverse into split
    ``seeds`` keys ("train", "val") under ``out``; returns the images per split."""
    out = Path(out)
    counts = {}
    for split, split_seeds in seeds.items():
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        n = 0
        for seed in split_seeds:
            sim = simulate(cfg, seed)
            ds, rng = sim.dataset, spawn_streams(seed)["render"]
            renderer = Renderer(sim.scene, ds.camera, cfg.render, rng)
            gt_t = ds.groundtruth.t_s
            for k in range(0, len(ds.frames), every):
                frame = ds.frames[k]
                j = int(np.argmin(np.abs(gt_t - frame.t_s)))
                img = renderer.render(quat_to_matrix(ds.groundtruth.q_BtoG[j]), ds.groundtruth.p_BinG_m[j], rng).image
                name = f"s{seed}_f{k:05d}"
                cv2.imwrite(str(out / "images" / split / f"{name}.png"), img)
                labels = yolo_labels(frame, ds.camera, min_width_px, min_height_px)
                (out / "labels" / split / f"{name}.txt").write_text("".join(line + "\n" for line in labels))
                n += 1
        counts[split] = n
    names = {int(c): c.label for c in LandmarkClass}
    (out / "data.yaml").write_text(yaml.safe_dump({"path": str(out.resolve()), "train": "images/train", "val": "images/val", "names": names}))
    return counts
