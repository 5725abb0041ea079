"""Maximum-likelihood aerial-to-ground landmark matching, MLLA (paper §3.2-3.5, Alg. 1).

Per frame, from the pose estimate and its covariance (``Matcher.match_frame``):

0. the detections as stereo observations (``measurement``); a trained detector's boxes
   with the noise its calibration states (``detect.box_noise.BoxNoise``: the range's
   bias, extra range, lateral and size sigmas, in units of the box's size), the part of
   it that a landmark's sightings share stated apart in the measurements
   (``LandmarkMeasurement.cov_shared_G_m2``) for the estimators' landmark variables;
1. search region (Alg. 1-3, ``search_region``): the k-sigma ellipse of the horizontal
   position covariance (+) the detectable sector at the camera. The ellipse also holds the
   map error (``P_xy + Sigma_map,xy``: a mapped landmark may sit that far from the true
   one); with an attitude covariance the sector widens by k sigma of the heading per side;
2. preselection: the map's x, y sit in a grid of square cells built once; the cells under
   the region's bounding box are read, then the exact region test (vectorised half
   planes); per class a distance
   matrix (a k-d tree for large regions) pairs each detection with the region's landmarks
   near its predicted landmark; then the class and the size gate ``|s_det - s_map| <=
   size_gate_rel s_map + size_gate_abs_m + k s_det sigma_r / r`` (k = ellipse_sigma; the
   last term, beyond the brief's gate, is the stereo range error the size inherits: 13 %
   at 150 m). ``s_det`` is the detector's ``w r / f`` rescaled to the box's angular width
   (a pixel off the axis spans cos^2(alpha) less angle) and to the corrected range;
   ``s_map`` is what a box measures of the map landmark from here
   (``Matcher.apparent_size``);
3. likelihood (eq. 5): the Gaussian likelihood of each candidate's map position given
   the landmark predicted from the state and the detection, ``p_L = p_BinG + R_BtoG
   (p_CinB + R_CtoB r_hat v)``, with ``S = state covariance at the landmark + R Sigma_C
   R^T (eq. 7-8) + Sigma_map (eq. 9)``; a candidate must pass the 3-dof chi-square gate;
4. beyond the paper, the choice among the gated candidates:

   * the size as a fourth dimension (§3.3 calls it informative among dense rocks; it
     also separates neighbouring craters, which 0.5 m of map error cannot). The stereo
     size shares the range error with the position along the ray, so the 4x4 covariance
     carries ``sigma_r^2 (s / r) v_G``; the size variance adds the class's relative sigma,
     the box edges (``sqrt(2) sigma_edge / w_px``), the range and the map's size error.
     The 4D distance must also pass its 4-dof gate;
   * the unmapped hypothesis: the detection may show a landmark too small for the map.
     A candidate stays eligible only if its density in (x, y, size) is ``ambiguity_ratio``
     times that of unmapped look-alikes, from the crater and rock size-frequency laws of
     the config below the orbital map's limits (``unmapped_test``);
   * joint assignment of the frame's detections (linear_sum_assignment over the 4D
     -log L, a dummy column per detection: as many detections as possible get an eligible
     candidate, none shares one) and the ambiguity test: the chosen 4D likelihood must
     exceed the sum of the detection's other size-gated candidates' by ``ambiguity_ratio``
     (the posterior odds against "one of the others": among crowded neighbours the best
     other alone overstates them; labels seed 70: 130 -> 98 false of 3500 fixes);
     with a detector that confuses classes, the others include the landmarks of the
     classes it takes for the box's, weighted (``assignment.class_alternatives``); with
     boxes that may show a part of their crater (``BoxNoise.partial_view``), each near
     crater larger than the box, as the box of a part of it (``partial``: its
     horizontal offset across the ray grows with the size the box misses, the box's size
     is uniform up to the crater's, weighted by the share of such boxes). Both can make a
     match ambiguous, never be one;
5. stage-1 false-match check (``consistency.frame_consistency``): reprojection and fix of
   each match against the prior fused with the frame's other fixes (leave-one-out);
6. a second pass (``refine_pass``): when the accepted fixes shrink the horizontal
   position covariance plus the map's at least twofold (a prior sigma above ~0.6 m with
   many fixes), steps 2-5 run again from the position fused with them
   (``refined_position``, common attitude error included), over the same region;
7. per match a ``LandmarkMeasurement`` (the map point and its covariance, the measured
   body -> landmark vector and its covariance; ``measurement.position_fixes`` turns them
   into the position fixes of eq. 6-12) and, from ``min_pnp_landmarks`` matches, a PnP
   pose fix (solved when ``FrameMatchResult.pose_fix`` is first read).

The result types are in ``outcomes``, the map's grid index and the region's candidates in
``index``, the joint assignment and the ambiguity test in ``assignment``, the unmapped
hypothesis in ``unmapped``.

Every detection ends matched or rejected with a ``RejectReason``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from mlla_graph import MllaError
from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config, MapModelConfig
from mlla_graph.detect.calibration import DetectorCalibration, run_calibration
from mlla_graph.mlla.assignment import Pairs, ambiguity, assign, class_alternatives, whitened
from mlla_graph.mlla.consistency import chi_square_threshold, frame_consistency, prior_information, refined_position
from mlla_graph.mlla.index import MapGrid, RegionCandidates
from mlla_graph.mlla.measurement import (
    LeverArms,
    MeasurementArrays,
    StereoObservations,
    across_axes,
    detection_observations,
    landmark_in_B,
    ray_covariance,
    state_cov_at_landmark,
)
from mlla_graph.mlla.outcomes import CODE, NO_REASON, FrameMatchResult, OutcomeColumns, RejectReason
from mlla_graph.mlla.partial import PartialViewModel
from mlla_graph.mlla.pnp import solve_pose_pnp
from mlla_graph.mlla.search_region import SearchRegion, search_region
from mlla_graph.mlla.unmapped import UnmappedPrior
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, DetectionColumns, Frame, LandmarkClass, Landmarks
from mlla_graph.world.orbital_map import map_covariance

# The second pass runs only when the refined horizontal covariance plus the map's has at
# most this share of the prior's plus the map's trace: below, the gates barely change.
_REFINE_MIN_GAIN = 0.5


_ROCK = int(LandmarkClass.ROCK)  # a plain int compares with int arrays far faster than the enum
# Reason by the number of preselection stages a detection passed (each implies the one
# before): class in the region, a candidate near, size, chi-square gates, unmapped test.
_STAGE_REASON = np.array(
    [CODE[RejectReason.NO_CANDIDATE], CODE[RejectReason.GATE], CODE[RejectReason.SIZE], CODE[RejectReason.GATE],
     CODE[RejectReason.UNMAPPED], NO_REASON],
    dtype=np.int8,
)


def _checked(a, shape: tuple[int, ...], name: str, covariance: bool = False) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    values = arr.ravel().tolist()  # Python floats: faster than numpy for a few values
    if not all(map(math.isfinite, values)):
        raise ValueError(f"{name} must be finite")
    if covariance:
        tol = 1e-9 * max(max(map(abs, values)), 1e-300)
        k = shape[0]
        rows = [values[i * k:(i + 1) * k] for i in range(k)]
        asym = max(abs(rows[i][j] - rows[j][i]) for i in range(k) for j in range(i))
        # A diagonally dominant symmetric matrix is positive semi-definite (Gershgorin);
        # only others need their eigenvalues.
        dominant = all(2.0 * r[i] >= sum(map(abs, r)) for i, r in enumerate(rows))
        if asym > tol or not (dominant or np.linalg.eigvalsh(arr)[0] >= -tol):
            raise ValueError(f"{name} must be a symmetric positive semi-definite covariance")
    return arr


class Matcher:
    """MLLA matcher over one orbital map; both estimators call ``match_frame``."""

    def __init__(
        self, landmarks_map: Landmarks, cfg: Config, camera: PinholeCamera | None = None, stereo: StereoModel | None = None,
        map_model: MapModelConfig | None = None, calibration: DetectorCalibration | None = None,
    ):
        """``camera`` and ``stereo`` default to the config's, ``map_model`` to
        ``cfg.mlla.map_model`` or the paper's; ``for_run`` takes all three from a run, and
        the detector's ``calibration``: its confidence model (``unmapped``) and its boxes'
        noise, added to each detection's measurement model (``measurement.with_box_noise``);
        None: every box is taken for a landmark, and for exact."""
        n = len(landmarks_map)
        if n == 0:
            raise MllaError("MLLA matcher: the orbital map is empty; it needs at least one landmark to match against")
        pos = np.asarray(landmarks_map.position_m, dtype=float)
        hsize = np.asarray(landmarks_map.horizontal_size_m, dtype=float)
        bad = ~(np.all(np.isfinite(pos), axis=1) & np.isfinite(hsize))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MllaError(
                f"MLLA matcher: map landmark id {int(landmarks_map.id[i])} (row {i}) has a non-finite position or size"
            )
        self.landmarks_map = landmarks_map
        self.cfg = cfg.mlla
        self.camera = camera if camera is not None else PinholeCamera.from_config(cfg.camera)
        self.stereo = stereo if stereo is not None else StereoModel.from_config(cfg)
        mm = map_model or cfg.mlla.map_model or MapModelConfig()
        self.map_model = mm
        self.cov_map = map_covariance(mm)
        self._pos = pos
        self._xy = np.ascontiguousarray(pos[:, :2])
        self._cls = np.asarray(landmarks_map.cls, dtype=np.int8)
        self._hsize = hsize
        self._size_xy = np.ascontiguousarray(np.asarray(landmarks_map.size_m, dtype=float)[:, :2])
        self._ids = np.asarray(landmarks_map.id, dtype=np.int64)
        self._grid = MapGrid(self._xy)
        self._gate_d2 = chi_square_threshold(self.cfg.gate_probability, 3)
        self._gate_d2_4 = chi_square_threshold(self.cfg.gate_probability, 4)
        self._size_var_map = mm.size_sigma_rel**2
        # Relative size variance of a detection per class value, and of the box edges [px^2].
        sigma_rel = {_ROCK: self.cfg.size_sigma_rel_rock}
        self._size_var_rel = np.array([sigma_rel.get(k, self.cfg.size_sigma_rel_crater) ** 2 for k in range(len(LandmarkClass))])
        self._box_var_px2 = 2.0 * self.cfg.box_edge_sigma_px**2
        self._log_ambiguity = math.log(self.cfg.ambiguity_ratio)
        self._alt_d2 = self._gate_d2_4 + 2.0 * self._log_ambiguity
        self._unmapped = UnmappedPrior(mm)
        self.calibration = calibration
        self._boxes = None if calibration is None else calibration.boxes
        self._alternatives = class_alternatives(None if calibration is None else calibration.class_confusion)
        views = None if self._boxes is None else self._boxes.partial_view()
        self._partial = None if views is None else PartialViewModel(*views, pos, self._alt_d2)
        # A false positive's density per class value: the detectable area, sizes up to the largest mapped one.
        area = math.radians(self.cfg.sector_fov_deg) * 0.5 * self.cfg.sector_range_m**2
        if self.cfg.detectable_area == "circle":
            area = math.pi * self.cfg.sector_range_m**2
        largest = np.array([hsize[self._cls == k].max(initial=0.0) for k in range(len(LandmarkClass))])
        self._false_density = 1.0 / (area * np.maximum(largest, 1e-3))
        # Pixel sigma of the box centre implied by the bearing cone (eq. 8), for PnP.
        self._sigma_px = self.camera.focal_px * math.tan(0.5 * self.stereo.bearing_cone_rad) / 3.0

    @classmethod
    def for_run(cls, ds, cfg: Config) -> "Matcher":
        """The matcher of a run (a ``Dataset``): its map, camera and stereo calibration, and
        the map model the config names, else the one the run states."""
        return cls(ds.map_landmarks, cfg, camera=ds.camera, stereo=ds.stereo, map_model=cfg.mlla.map_model or ds.map_model,
                   calibration=run_calibration(ds, cfg))

    def search_region(
        self, R_BtoG: np.ndarray, p_BinG: np.ndarray, P_pos: np.ndarray, P_att: np.ndarray | None = None
    ) -> SearchRegion:
        """k-sigma ellipse of ``P_pos[:2, :2] + Sigma_map[:2, :2]`` (+) the detectable area
        at the camera, turned to the optical axis projected on the ground (Alg. 1)."""
        c = self.cfg
        R_CtoG, p_CinG = self.camera.pose_in_G(R_BtoG, p_BinG)
        heading = math.atan2(R_CtoG[1, 2], R_CtoG[0, 2])
        fov = math.radians(c.sector_fov_deg)
        if P_att is not None:
            fov += 2.0 * c.ellipse_sigma * math.sqrt(max(P_att[2, 2], 0.0))
        return search_region(
            p_CinG[:2],
            heading,
            P_pos[:2, :2] + self.cov_map[:2, :2],
            c.ellipse_sigma,
            c.detectable_area,
            min(fov, 2.0 * math.pi),
            c.sector_range_m,
            c.polygon_vertices,
        )

    def apparent_size(self, rows: np.ndarray, p_CinG: np.ndarray) -> np.ndarray:
        """Width [m] a box measures of map landmarks ``rows`` seen from ``p_CinG``: a
        crater's diameter; for a rock (an ellipsoid with horizontal axes size_x, size_y
        along x, y of G) the extent across the horizontal line of sight,
        ``sqrt((size_x sin psi)^2 + (size_y cos psi)^2)`` at azimuth psi."""
        out = self._hsize[rows]
        is_rock = self._cls[rows] == _ROCK
        if is_rock.any():
            rock = rows[is_rock]
            d = self._xy[rock] - p_CinG[:2]
            dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
            # |d x e_x| / |d| = |sin psi|, d_x / |d| = cos psi
            out[is_rock] = np.hypot(self._size_xy[rock, 0] * d[:, 1], self._size_xy[rock, 1] * d[:, 0]) / dist
        return out

    def region_candidates(self, region: SearchRegion) -> np.ndarray:
        """Map row indices inside the region: the grid cells under its bounding box, then
        the exact test."""
        idx = self._grid.rows_in(*region.bounding_box)
        return idx[region.contains_xy(self._xy.take(idx, axis=0))]

    def match_frame(
        self,
        frame: Frame,
        R_BtoG: np.ndarray,
        p_BinG: np.ndarray,
        P_pos: np.ndarray,
        P_att: np.ndarray | None = None,
        P_att_pos: np.ndarray | None = None,
    ) -> FrameMatchResult:
        """Match a frame's detections against the map from the current estimate.

        ``R_BtoG`` (3x3), ``p_BinG`` (3,) [m]: pose estimate. ``P_pos`` (3x3) [m^2]:
        position covariance in G. ``P_att`` (3x3) [rad^2]: optional attitude covariance
        of the rotation-vector error about the axes of G (``R = Exp(dtheta) R_hat``), and
        ``P_att_pos = E[dtheta dp^T]`` (3x3) its optional cross-covariance with position.
        """
        R_BtoG = _checked(R_BtoG, (3, 3), "R_BtoG")
        p_BinG = _checked(p_BinG, (3,), "p_BinG")
        P_pos = _checked(P_pos, (3, 3), "P_pos", covariance=True)
        P_att = None if P_att is None else _checked(P_att, (3, 3), "P_att", covariance=True)
        P_att_pos = None if P_att_pos is None else _checked(P_att_pos, (3, 3), "P_att_pos")
        if P_att_pos is not None and P_att is None:
            raise ValueError("P_att_pos needs P_att")
        fo = self._observe(frame, R_BtoG)
        arms = None if P_att is None else LeverArms(fo.w_G, P_att)
        prior = (p_BinG, P_pos, prior_information(P_pos))  # what both passes' stage-1 checks fuse against
        region = self.search_region(R_BtoG, p_BinG, P_pos, P_att)
        rc = RegionCandidates(region, self.region_candidates(region), self._xy, self._cls)
        dec = self._decide(fo, rc, R_BtoG, p_BinG, P_pos, arms, P_att_pos, prior)
        refined = False
        map_xy, prior_xy = self.cov_map[0, 0] + self.cov_map[1, 1], P_pos[0, 0] + P_pos[1, 1]
        # The refined covariance is positive semi-definite: it can only halve the sum with
        # the map's when the prior's trace exceeds the map's.
        if self.cfg.refine_pass and len(dec.fix_idx) and prior_xy > map_xy:
            p_ref, P_ref, P_att_pos_ref = refined_position(
                dec.fix_p, dec.fix_cov, fo.w_G.take(dec.fix_idx, axis=0), p_BinG, P_pos, P_att, P_att_pos, prior[2]
            )
            if P_ref[0, 0] + P_ref[1, 1] + map_xy <= _REFINE_MIN_GAIN * (prior_xy + map_xy):
                p_BinG, refined = p_ref, True
                dec = self._decide(fo, rc, R_BtoG, p_ref, P_ref, arms, P_att_pos_ref, prior)
        return self._result(frame, fo, rc, dec, R_BtoG, p_BinG, refined)

    def _observe(self, frame: Frame, R_BtoG: np.ndarray) -> _FrameObs:
        """What the detections say independently of the position estimate: partial and
        range rejections, landmark vectors (eq. 6-12), measurement covariances, sizes and
        the size's terms of the 4x4 covariance (module docstring, step 4)."""
        dets, cols = frame.detections, frame.columns
        box, range_raw, cls = cols.bbox_px, cols.range_m, cols.cls
        obs, var_rel_box, shared = detection_observations(cols, self.camera, self.stereo, self._boxes)
        is_partial = cols.partial | self.camera.touches_border(box)
        reason = np.where(obs.valid, NO_REASON, CODE[RejectReason.RANGE])
        reason = np.where(is_partial, CODE[RejectReason.PARTIAL], reason)
        live = reason == NO_REASON
        w_B = landmark_in_B(self.camera, obs.p_LinC_m)
        R_CtoG = R_BtoG @ self.camera.R_CtoB
        v_G = obs.bearing_C @ R_CtoG.T
        sigma_r, rel_range = obs.sigma_range_m, obs.sigma_range_m / obs.range_m
        s_det, var_rel = self.detected_sizes(cols, obs)
        var_rel = var_rel + var_rel_box
        false_odds = None
        if self.calibration is not None:  # fitted on the raw stereo range
            p_true = np.clip(self.calibration.probability(cls, cols.confidence, range_raw), 1e-9, 1.0)
            false_odds = (1.0 - p_true) / p_true
        return _FrameObs(
            dets=dets,
            obs=obs,
            reason=reason.astype(np.int8),
            live=live,
            w_B=w_B,
            w_G=w_B @ R_BtoG.T,
            cov_meas_G=ray_covariance(v_G, sigma_r, obs.sigma_lateral_m, obs.sigma_vertical_m, R_CtoG[:, 1]),
            cov_shared_G=None if shared is None else ray_covariance(v_G, *shared, R_CtoG[:, 1]),
            s_det=s_det,
            var_rel=var_rel,
            cls=cls,
            live_by_cls={k: li for k in range(len(LandmarkClass)) if len(li := (live & (cls == k)).nonzero()[0])},
            size_margin=self.cfg.ellipse_sigma * s_det * rel_range,
            size_cross=(sigma_r * s_det * rel_range)[:, None] * v_G,
            size_var=s_det**2 * (var_rel + self._size_var_map),
            false_odds=false_odds,
            h_G=None if self._partial is None else across_axes(v_G, R_CtoG[:, 1])[0],
        )

    def _decide(
        self, fo: _FrameObs, rc: RegionCandidates, R_BtoG, p_BinG, P_pos, arms: LeverArms | None, P_att_pos, prior
    ) -> _Decision:
        """One matching pass over the region candidates from the position estimate
        (p_BinG, P_pos): preselection, likelihoods, assignment, ambiguity and the stage-1
        check, which always fuses against ``prior`` (the caller's estimate). ``arms``: the
        attitude covariance's terms at the detections' lever arms (None without one), which
        both passes share."""
        n, w_G = len(fo.dets), fo.w_G
        reason = fo.reason.copy()
        # Covariance of the landmark predicted from the state and the detection (eq. 5-9);
        # NaN for a detection without a range, which is not live and pairs with nothing.
        state = state_cov_at_landmark(w_G, P_pos) if arms is None else arms.state_cov(P_pos, P_att_pos)
        S = state + fo.cov_meas_G + self.cov_map
        p_CinG = p_BinG + R_BtoG @ self.camera.p_CinB_m
        pairs = self._score_pairs(fo, rc, p_CinG, p_BinG + w_G, S, reason)
        chosen = assign(pairs, n, self.cfg.joint_assignment)
        ratio = ambiguity(pairs, chosen, reason, self._log_ambiguity)

        # Stage-1 consistency of the surviving matches against the frame's other fixes.
        acc = (reason == NO_REASON).nonzero()[0]
        points = self._pos.take(pairs.row[chosen[acc]], axis=0)
        w_acc = w_G.take(acc, axis=0)
        fix_p = points - w_acc  # eq. 6
        fix_cov = fo.cov_meas_G.take(acc, axis=0) + self.cov_map  # eq. 6-9
        reproj = np.full(n, np.nan)
        ok = np.zeros(len(acc), dtype=bool)
        if len(acc):
            # The attitude error moves a landmark's reprojection and its fix by [w]_x dtheta.
            att = np.zeros((len(acc), 3, 3)) if arms is None else arms.att.take(acc, axis=0)
            cov_points = self.cov_map + att
            p_prior, P_prior, info_prior = prior
            ok, reproj[acc] = frame_consistency(
                self.camera,
                R_BtoG,
                p_prior,
                P_prior,
                fix_p,
                fix_cov + att,
                points,
                cov_points,
                fo.obs.center_px.take(acc, axis=0),
                fo.obs.p_LinC_m.take(acc, axis=0),
                self.cfg.reprojection_gate_px,
                self.cfg.gate_probability,
                info_prior,
            )
            reason[acc[~ok]] = CODE[RejectReason.REPROJECTION]
        # Scores of the chosen candidate, or of the best one where none was chosen (NaN
        # without a size-gated candidate).
        d2 = np.where(chosen >= 0, pairs.d2[chosen] if len(pairs.d2) else np.nan, pairs.best_d2)
        log_lik = np.full(n, np.nan)
        log_lik[pairs.has] = -0.5 * (3.0 * math.log(2.0 * math.pi) + pairs.logdet_S + d2[pairs.has])
        return _Decision(
            pairs=pairs, chosen=chosen, reason=reason, d2=d2, log_lik=log_lik, ratio=ratio, reproj=reproj,
            fix_idx=acc[ok], fix_p=fix_p.compress(ok, axis=0), fix_cov=fix_cov.compress(ok, axis=0),
        )

    def _result(
        self, frame: Frame, fo: _FrameObs, rc: RegionCandidates, dec: _Decision, R_BtoG, p_BinG, refined: bool
    ) -> FrameMatchResult:
        """Outcomes, landmark measurements (eq. 6-12) and the PnP problem of the pose fix
        (solved on first read of ``pose_fix``)."""
        n = len(fo.dets)
        keep = dec.fix_idx
        rows_k = dec.pairs.row[dec.chosen[keep]]
        points = self._pos.take(rows_k, axis=0)
        # Copies of the pose: the caller may reuse its arrays before the result is read.
        R_BtoG = R_BtoG.copy()
        arrays = MeasurementArrays(
            float(frame.t_s), points, fo.w_B.take(keep, axis=0), R_BtoG, fo.cov_meas_G.take(keep, axis=0), self.cov_map,
            self._ids[rows_k], None if fo.cov_shared_G is None else fo.cov_shared_G.take(keep, axis=0),
        )
        pose_problem = None
        if len(keep) >= self.cfg.min_pnp_landmarks:
            pose_problem = partial(
                solve_pose_pnp,
                frame.t_s,
                self.camera,
                points,
                fo.obs.center_px.take(keep, axis=0),
                self._ids[rows_k],
                self.cov_map,
                self._sigma_px,
                R_BtoG,
                p_BinG.copy(),
                self.cfg.gate_probability,
            )
        landmark_id = np.full(n, -1, dtype=np.int64)
        landmark_id[keep] = self._ids[rows_k]
        scores = (dec.pairs.n_class, np.sqrt(dec.d2), dec.log_lik, dec.ratio, dec.reproj)
        columns = OutcomeColumns(frame, landmark_id, dec.reason, scores, keep.tolist(), arrays)
        return FrameMatchResult(
            t_s=frame.t_s, region=rc.region, n_region_landmarks=len(rc.rows), _columns=columns,
            _pose_problem=pose_problem, refined=refined,
        )

    def detected_sizes(self, cols: DetectionColumns, obs: StereoObservations) -> tuple[np.ndarray, np.ndarray]:
        """Sizes of detections (``Frame.columns``) rescaled to the box's angular width and
        the range of their observations ``obs`` (n,) [m], and their stated relative variance
        without the map's size error and a detector's box noise (n,) (module docstring,
        step 4)."""
        box, range_raw, size_raw, cls, range_m = cols.bbox_px, cols.range_m, cols.size_m, cols.cls, obs.range_m
        rel_range = obs.sigma_range_m / range_m
        width_px = box[:, 2] - box[:, 0]
        # The detector's size w r / f takes the box width as an angle w / f; off the axis a
        # pixel spans less angle (u = f tan(alpha)), by cos^2(alpha): 18 % at the image
        # edge. Rescale to the box's true angular width, and to the corrected range.
        f = self.camera.focal_px
        edges = np.arctan((box[:, ::2] - self.camera.cx_px) / f)
        angle = edges[:, 1] - edges[:, 0]
        to_angular = np.divide(angle * f, width_px, out=np.ones_like(width_px), where=width_px > 0)
        s_det = size_raw * range_m / range_raw * to_angular
        var_rel = self._size_var_rel[cls] + self._box_var_px2 / np.maximum(width_px, 1.0) ** 2 + rel_range**2
        return s_det, var_rel

    def _score_pairs(self, fo: _FrameObs, rc: RegionCandidates, p_CinG, p_pred, S, reason) -> Pairs:
        """The (detection, candidate) pairs of the frame that pass class and size gates,
        scored at once, and the partial views among the near ones (``partial``); a pair is
        eligible ("gated") inside both chi-square gates and, with the unmapped test, when
        likelier than an unmapped look-alike. Sets NO_CANDIDATE / SIZE / GATE / UNMAPPED.
        Only region candidates within ``sqrt(_alt_d2 lambda_max(S_xy))`` of a detection's
        predicted landmark are paired: farther ones have d^2 > _alt_d2, so they can neither
        be gated nor make a choice ambiguous; SIZE means that those all fail the size gate
        ``|s_det - s_map| <= size_gate_rel s_map + size_gate_abs_m + k s_det sigma_r / r``.
        Distances: the Cholesky factor of the 4x4 [position, size] covariance (cross term
        ``sigma_r^2 (s / r) v_G``), its 3x3 block S's, for detections with a size-gated pair."""
        c = self.cfg
        n, s_det = len(fo.dets), fo.s_det
        a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        radius2 = self._alt_d2 * (0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b))
        px, py = p_pred[:, 0], p_pred[:, 1]
        dets, rows, costs, owns = [np.zeros(0, np.intp)], [np.zeros(0, np.intp)], [np.zeros(0)], [np.zeros(0, bool)]
        for k, li in fo.live_by_cls.items():
            for kl, cost in self._alternatives[k]:  # its own class first, then the confused ones
                if kl in rc.by_cls:
                    i, j = rc.near(kl, px[li], py[li], radius2[li])
                    dets.append(li[i])
                    rows.append(rc.by_cls[kl][j])
                    costs.append(np.full(len(i), cost))
                    owns.append(np.full(len(i), kl == k))
        det = np.concatenate(dets)
        order = det.argsort(kind="stable")  # pairs grouped by detection, ascending
        det, row, class_cost = det[order], np.concatenate(rows)[order], np.concatenate(costs)[order]
        own = np.concatenate(owns)[order]  # of the box's class: the pairs that can be chosen
        n_near = np.bincount(det[own], minlength=n)
        s_map = self.apparent_size(row, p_CinG)
        before_size = (det, row, s_map, class_cost)
        keep = np.abs(s_det[det] - s_map) <= c.size_gate_rel * s_map + c.size_gate_abs_m + fo.size_margin[det]
        det, row, s_map, class_cost, own = det[keep], row[keep], s_map[keep], class_cost[keep], own[keep]
        n_size = np.bincount(det[own], minlength=n)
        n_pairs = np.bincount(det, minlength=n)  # the confused classes' pairs too
        has = n_pairs.nonzero()[0]
        start = det.searchsorted(has)
        slot = np.arange(len(has)).repeat(n_pairs[has])  # each pair's detection among has
        S4 = np.empty((len(has), 4, 4))
        S4[:, :3, :3] = S.take(has, axis=0)
        S4[:, :3, 3] = S4[:, 3, :3] = fo.size_cross.take(has, axis=0)
        S4[:, 3, 3] = fo.size_var[has]
        L4 = np.linalg.cholesky(S4)
        r4 = np.empty((len(det), 4))
        r4[:, :3] = self._pos.take(row, axis=0) - p_pred.take(det, axis=0)
        r4[:, 3] = s_map - s_det[det]
        L = L4.take(slot, axis=0)
        z = whitened(L, r4)
        d2 = z[0] * z[0] + z[1] * z[1] + z[2] * z[2]
        # The 4D distance is at least the 3D one: beyond _alt_d2 a pair can neither pass the
        # 4D gate nor be an alternative that makes a gated choice ambiguous; left at inf.
        d2_4 = np.where(d2 <= self._alt_d2, d2 + z[3] * z[3], np.inf)
        gated = own & (d2 <= self._gate_d2) & (d2_4 <= self._gate_d2_4)
        d2_4 = d2_4 + class_cost  # -2 log q: another class's candidate as the ambiguity test weighs it
        n_inside = np.bincount(det[gated], minlength=n)
        if c.unmapped_test:
            g = gated.nonzero()[0]
            dg = det[g]
            odds = None if fo.false_odds is None else fo.false_odds[dg]
            log_alt = self._unmapped.log_alternative(fo.cls[dg], fo.s_det[dg], fo.var_rel[dg], odds, self._false_density)
            unmapped = self._unmapped.likelier(d2_4[g], z[2][g], z[3][g], L.take(g, axis=0), log_alt, self._log_ambiguity)
            gated[g[unmapped]] = False
        n_gated = np.bincount(det[gated], minlength=n)
        # Each stage passed implies the ones before it; the first one failed names the reason.
        n_class = np.where(fo.live, rc.counts[fo.cls], 0)
        stage = (n_class > 0).astype(np.intp) + (n_near > 0) + (n_size > 0) + (n_inside > 0) + (n_gated > 0)
        reason[fo.live] = _STAGE_REASON[stage[fo.live]]
        # Pairs are grouped by detection (ascending): per-detection minima by reduceat.
        best_d2 = np.full(n, np.nan)
        if len(has):
            best_d2[has] = np.minimum.reduceat(np.where(own, d2, np.inf), start)
            best_d2[np.isinf(best_d2)] = np.nan
        views = (None if self._partial is None or fo.h_G is None
                 else self._partial.alternatives(fo.cls, fo.s_det, fo.h_G, before_size, has, L4, p_pred))
        return Pairs(
            det=det, row=row, d2=d2, d2_4=d2_4, gated=gated, n_class=n_class, best_d2=best_d2, has=has, start=start,
            logdet_S=2.0 * np.log(L4[:, 0, 0] * L4[:, 1, 1] * L4[:, 2, 2]), partial=views,
        )


@dataclass(frozen=True, eq=False)
class _FrameObs:
    """A frame's detections as the matcher sees them, independent of the position estimate."""

    dets: tuple[Detection, ...]
    obs: StereoObservations
    reason: np.ndarray  # (n,) int8: PARTIAL / RANGE codes, else NO_REASON
    live: np.ndarray  # (n,) bool: neither partial nor without range
    w_B: np.ndarray  # (n, 3) body -> landmark in B (eq. 6, 12)
    w_G: np.ndarray  # (n, 3) the same in G with the estimated attitude
    cov_meas_G: np.ndarray  # (n, 3, 3) measurement covariance in G (eq. 7-8)
    cov_shared_G: np.ndarray | None  # (n, 3, 3) the part of it a landmark's sightings share (BoxNoise.share); None: none
    s_det: np.ndarray  # (n,) detected size, angular-width and range corrected [m]
    var_rel: np.ndarray  # (n,) its relative variance, without the map's size error
    cls: np.ndarray  # (n,) class values
    live_by_cls: dict[int, np.ndarray]  # live detections (ascending) per class value
    size_margin: np.ndarray  # (n,) k s_det sigma_r / r, the size gate's range term [m]
    size_cross: np.ndarray  # (n, 3) sigma_r^2 (s_det / r) v_G: size x position covariance [m^2]
    size_var: np.ndarray  # (n,) size variance, the map's size error included [m^2]
    false_odds: np.ndarray | None  # (n,) (1 - P) / P of the calibrated confidence; None: no calibration
    h_G: np.ndarray | None  # (n, 3) the horizontal axis across the ray in G (measurement.across_axes); None: no partial views


@dataclass(frozen=True, eq=False)
class _Decision:
    """One matching pass over a frame."""

    pairs: Pairs
    chosen: np.ndarray  # (n,) chosen pair per detection, -1 for none
    reason: np.ndarray  # (n,) int8 reason codes, NO_REASON for a match
    d2: np.ndarray  # (n,) position Mahalanobis^2 of the chosen (or best) candidate
    log_lik: np.ndarray  # (n,) its position log-likelihood (eq. 5)
    ratio: np.ndarray  # (n,) likelihood ratio to the alternatives summed
    reproj: np.ndarray  # (n,) reprojection residual [px]
    fix_idx: np.ndarray  # (k,) detections matched after the stage-1 check
    fix_p: np.ndarray  # (k, 3) their position fixes (eq. 6)
    fix_cov: np.ndarray  # (k, 3, 3) and covariances (eq. 6-9)
