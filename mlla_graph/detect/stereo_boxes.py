"""An image detector's boxes as a ``Frame`` (``detect.yolo``'s and the rendered labels',
``sim.rendered``): each box keeps its class and confidence, gets the stereo range of its
centre (the stereo depth at the bisector of its edge rays, ``PinholeCamera.box_centre_px``,
scaled to the range along the bearing, as the semantic camera does) and the size
``w r / f``; a box touching the image border is partial, a box without a stereo depth at
its centre is dropped."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from mlla_graph.camera import PinholeCamera
from mlla_graph.types import Detection, Frame, LandmarkClass


def stereo_frame(camera: PinholeCamera, t_s: float, box_px: ArrayLike, cls: ArrayLike, confidence: ArrayLike,
                 depth_m: np.ndarray, true_id: ArrayLike | None = None) -> Frame:
    """The frame at ``t_s`` of boxes ``box_px`` (n, 4) [px], of LandmarkClass values ``cls``
    (n,) and ``confidence`` (n,), ranged on the stereo depth map ``depth_m`` (H, W) [m]
    (NaN or <= 0: none); ``true_id`` (n,) names their landmarks (None: -1, unknown)."""
    box = np.asarray(box_px, dtype=float).reshape(-1, 4)
    n = len(box)
    cls, conf = np.asarray(cls, dtype=int).reshape(n), np.asarray(confidence, dtype=float).reshape(n)
    ids = np.full(n, -1, dtype=np.int64) if true_id is None else np.asarray(true_id, dtype=np.int64).reshape(n)
    if not n:
        return Frame(t_s=float(t_s), detections=())
    centre = camera.box_centre_px(box)
    iu = np.clip(centre[:, 0].astype(int), 0, camera.width_px - 1)
    iv = np.clip(centre[:, 1].astype(int), 0, camera.height_px - 1)
    measured = np.asarray(depth_m)[iv, iu].astype(float)  # the boxes' pixels only, not a copy of the map
    measured[~(measured > 0)] = np.nan
    rng_m = measured / camera.bearing_C(centre)[:, 2]
    partial = camera.touches_border(box)
    dets = tuple(
        Detection(cls=LandmarkClass(int(c)), bbox_px=tuple(b), confidence=float(p), range_m=float(r),
                  size_m=float((b[2] - b[0]) * r / camera.focal_px), partial=bool(pa), true_id=int(i))
        for c, b, p, r, pa, i in zip(cls, box.tolist(), conf, rng_m, partial, ids)
        if np.isfinite(r)
    )
    return Frame(t_s=float(t_s), detections=dets)
