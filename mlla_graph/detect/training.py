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
from mlla_graph.detect.images import box_area
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.random_streams import spawn_streams
from mlla_graph.sim.render import Renderer
from mlla_graph.sim.scenario import simulate
from mlla_graph.types import Frame, LandmarkClass


def label_boxes(frame: Frame, min_width_px: float, min_height_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Classes (n,) and boxes (n, 4) [px] of a semantic-camera frame's labels (module doc)."""
    keep = [d for d in frame.detections
            if d.true_id >= 0 and d.bbox_px[2] - d.bbox_px[0] >= min_width_px and d.bbox_px[3] - d.bbox_px[1] >= min_height_px]
    return np.array([int(d.cls) for d in keep], dtype=int), np.array([d.bbox_px for d in keep], dtype=float).reshape(-1, 4)


def _lines(cls: np.ndarray, box: np.ndarray, w: float, h: float) -> list[str]:
    return [f"{c} {0.5 * (b[0] + b[2]) / w:.6f} {0.5 * (b[1] + b[3]) / h:.6f} {(b[2] - b[0]) / w:.6f} {(b[3] - b[1]) / h:.6f}"
            for c, b in zip(cls.tolist(), box)]


def yolo_labels(frame: Frame, camera: PinholeCamera, min_width_px: float, min_height_px: float) -> list[str]:
    """The label lines of a semantic-camera frame (module doc)."""
    return _lines(*label_boxes(frame, min_width_px, min_height_px), float(camera.width_px), float(camera.height_px))


def tiles(image: np.ndarray, cls: np.ndarray, box: np.ndarray, size: int, min_inside: float = 0.6):
    """Square ``size`` tiles of an image at its own resolution, overlapping by a quarter,
    with the boxes that lie at least ``min_inside`` of their area in them (clipped); tiles
    without a box are left out. Yields (tile, label lines)."""
    H, W = image.shape
    step = max(1, (3 * size) // 4)
    for y0 in sorted({*range(0, max(H - size, 0) + 1, step), max(H - size, 0)}):
        for x0 in sorted({*range(0, max(W - size, 0) + 1, step), max(W - size, 0)}):
            clipped = np.column_stack([np.clip(box[:, 0] - x0, 0, size), np.clip(box[:, 1] - y0, 0, size),
                                       np.clip(box[:, 2] - x0, 0, size), np.clip(box[:, 3] - y0, 0, size)])
            inside = box_area(clipped) >= min_inside * box_area(box)
            if inside.any():
                yield image[y0:y0 + size, x0:x0 + size], _lines(cls[inside], clipped[inside], size, size)


def write_training_set(
    cfg: Config, seeds: dict[str, Iterable[int]], every: int, out: str | Path,
    min_width_px: float = 6.0, min_height_px: float = 3.0, tile_px: int | None = None,
) -> dict[str, int]:
    """Render every ``every``-th frame of each seed's simulated traverse into split
    ``seeds`` keys ("train", "val") under ``out``; with ``tile_px``, the training split holds
    tiles of that size (``tiles``) instead of whole frames. Returns the images per split."""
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
                if tile_px and split == "train":
                    parts = list(tiles(img, *label_boxes(frame, min_width_px, min_height_px), tile_px))
                else:
                    parts = [(img, yolo_labels(frame, ds.camera, min_width_px, min_height_px))]
                for t, (part, lines) in enumerate(parts):
                    name = f"s{seed}_f{k:05d}_t{t}"
                    cv2.imwrite(str(out / "images" / split / f"{name}.png"), part)
                    (out / "labels" / split / f"{name}.txt").write_text("".join(line + "\n" for line in lines))
                    n += 1
        counts[split] = n
    names = {int(c): c.label for c in LandmarkClass}
    spec = {"path": str(out.resolve()), "train": "images/train", "val": "images/val", "names": names}
    (out / "data.yaml").write_text(yaml.safe_dump(spec))
    return counts
