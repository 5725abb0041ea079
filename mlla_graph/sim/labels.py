"""Detector labels from what a rendered image shows (``sim.render``'s instance and
incidence buffers), not from where a landmark is.

A landmark labels a frame when the image shows it:

* at least ``min_pixels`` visible pixels carry its id (in front of everything else);
* at least ``min_signature_px`` of them are a *signature*: in shadow (solar incidence
  cosine 0), or a wall lit at ``lit_ratio`` times the incidence on level ground
  (``sin(sun elevation)``) or more. Level regolith under a low sun is a smooth grey whose
  albedo texture varies by ~15 %; a shadow or a sun-facing wall is what sets a crater or
  a rock apart from it;
* it is not a crater the camera stands in (its rim circle around the camera's ground
  point): its floor fills the view without an outline.

The label's box is the bounding box of the visible pixels, ``(x0, y0, x1, y1)`` in pixel
edges (a pixel ``u`` spans ``[u, u + 1)``), its class the landmark's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from mlla_graph.sim.render import RenderedFrame
from mlla_graph.types import LandmarkClass, Landmarks


@dataclass(frozen=True)
class LabelRule:
    min_pixels: int = 16
    min_signature_px: int = 8
    lit_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.min_pixels < 1 or self.min_signature_px < 0 or self.lit_ratio <= 1.0:
            raise ValueError(f"LabelRule needs min_pixels >= 1, min_signature_px >= 0 and lit_ratio > 1, got {self}")


@dataclass(frozen=True)
class Labels:
    id: np.ndarray  # (n,) landmark ids
    cls: np.ndarray  # (n,) LandmarkClass values
    box_px: np.ndarray  # (n, 4) x0, y0, x1, y1 [px]
    n_pixels: np.ndarray  # (n,) visible pixels
    n_signature: np.ndarray  # (n,) of them in shadow or lit walls

    def __len__(self) -> int:
        return len(self.id)


def image_labels(frame: RenderedFrame, landmarks: Landmarks, sun_elevation_deg: float, rule: LabelRule = LabelRule()) -> Labels:
    """The labels of one rendered frame (module doc); ``landmarks`` name the classes."""
    inst = frame.instance
    seen = inst >= 0
    if not seen.any():
        empty = np.zeros(0, dtype=np.int64)
        return Labels(empty, empty.astype(np.int8), np.zeros((0, 4)), empty, empty)
    ids, index = np.unique(inst[seen], return_inverse=True)
    n_pix = np.bincount(index, minlength=len(ids))
    mu0 = frame.incidence[seen]
    signature = (mu0 <= 0.0) | (mu0 >= rule.lit_ratio * math.sin(math.radians(sun_elevation_deg)))
    n_sig = np.bincount(index, weights=signature, minlength=len(ids)).astype(np.int64)
    keep = (n_pix >= rule.min_pixels) & (n_sig >= rule.min_signature_px)
    k = _index_of(landmarks, ids)
    around = np.hypot(*(landmarks.position_m[k, :2] - frame.p_CinG_m[:2]).T) < 0.5 * landmarks.size_m[k, 0]
    keep &= ~(around & (landmarks.cls[k] != LandmarkClass.ROCK))
    # Bounding boxes of every id at once: the labelled image's object slices.
    lab = np.zeros(inst.shape, dtype=np.int32)
    lab[seen] = index + 1
    slices = ndimage.find_objects(lab, max_label=len(ids))
    box = np.array([[s[1].start, s[0].start, s[1].stop, s[0].stop] for s in slices], dtype=float)
    return Labels(ids[keep].astype(np.int64), landmarks.cls[k][keep].astype(np.int8), box[keep], n_pix[keep], n_sig[keep])


def _index_of(landmarks: Landmarks, ids: np.ndarray) -> np.ndarray:
    """Rows of ``landmarks`` holding ``ids``; a ValueError for an id not among them."""
    order = np.argsort(landmarks.id, kind="stable")
    at = np.clip(np.searchsorted(landmarks.id, ids, sorter=order), 0, max(len(order) - 1, 0))
    rows = order[at] if len(order) else np.zeros(len(ids), dtype=int)
    missing = ~(landmarks.id[rows] == ids) if len(order) else np.ones(len(ids), dtype=bool)
    if missing.any():
        raise ValueError(f"instance ids {ids[missing][:5].tolist()} are not among the landmarks given")
    return rows
