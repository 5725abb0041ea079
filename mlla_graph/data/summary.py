"""A run's headline numbers, as printed by ``mlla simulate`` and ``mlla info``."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mlla_graph.types import Dataset, LandmarkClass, Landmarks


@dataclass(frozen=True)
class DatasetSummary:
    duration_s: float
    imu_samples: int
    path_length_m: float | None
    true_craters: int | None
    true_rocks: int | None
    map_craters: int | None
    map_rocks: int | None
    frames: int | None
    detections_per_frame: float | None
    full_view_detections_per_frame: float | None
    vo_measurements: int | None
    external_fixes: int | None
    has_initial_state: bool
    streams: dict[str, int] | None = None  # samples per state source's stream

    def as_dict(self) -> dict:
        return asdict(self)

    def format(self) -> str:
        """One line per part the run has (a run without frames shows no frame line)."""

        def show(v, fmt="{}"):
            return "-" if v is None else fmt.format(v)

        lines = [f"duration          {self.duration_s:.1f} s, {self.imu_samples} IMU samples"]
        if self.path_length_m is not None:
            lines.append(f"path length       {self.path_length_m:.1f} m")
        if self.true_craters is not None:
            lines.append(f"true landmarks    {self.true_craters} craters, {self.true_rocks} rocks")
        if self.map_craters is not None:
            lines.append(f"orbital map       {self.map_craters} craters, {self.map_rocks} rocks")
        if self.frames is not None:
            lines.append(
                f"frames            {self.frames}, detections/frame {show(self.detections_per_frame, '{:.1f}')}"
                f" ({show(self.full_view_detections_per_frame, '{:.1f}')} full view)"
            )
        if self.vo_measurements is not None:
            lines.append(f"visual odometry   {self.vo_measurements} keyframe pairs")
        if self.external_fixes is not None:
            lines.append(f"external fixes    {self.external_fixes}")
        for name, n in (self.streams or {}).items():
            lines.append(f"stream {name:<10} {n} samples")
        lines.append(f"initial state     {'meta.yaml' if self.has_initial_state else 'none: the estimators align from the data'}")
        return "\n".join(lines)


def _counts(lm: Landmarks | None) -> tuple[int | None, int | None]:
    if lm is None:
        return None, None
    rocks = int(np.count_nonzero(lm.cls == LandmarkClass.ROCK))
    return len(lm) - rocks, rocks


def summarize(ds: Dataset) -> DatasetSummary:
    gt = ds.groundtruth
    length = None if gt is None else float(np.linalg.norm(np.diff(gt.p_BinG_m, axis=0), axis=1).sum())
    tc, tr = _counts(ds.true_landmarks)
    mc, mr = _counts(ds.map_landmarks)
    frames = ds.frames
    per_frame = full = None
    if frames:
        per_frame = float(np.mean([len(f.detections) for f in frames]))
        full = float(np.mean([sum(not d.partial for d in f.detections) for f in frames]))
    return DatasetSummary(
        duration_s=float(ds.imu.t_s[-1] - ds.imu.t_s[0]),
        imu_samples=len(ds.imu),
        path_length_m=length,
        true_craters=tc,
        true_rocks=tr,
        map_craters=mc,
        map_rocks=mr,
        frames=None if frames is None else len(frames),
        detections_per_frame=per_frame,
        full_view_detections_per_frame=full,
        vo_measurements=None if ds.vo is None else len(ds.vo),
        external_fixes=None if ds.fixes is None else len(ds.fixes),
        has_initial_state=ds.initial is not None,
        streams=None if ds.streams is None else {name: len(st.values) for name, st in sorted(ds.streams.items())},
    )
