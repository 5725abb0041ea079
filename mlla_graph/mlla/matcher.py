"""Maximum-likelihood aerial-to-ground landmark matching, MLLA (paper §3.2-3.5, Alg. 1).

Per frame, from the pose estimate and its covariance (``Matcher.match_frame``):

1. search region (Alg. 1-3, ``search_region``): the k-sigma ellipse of the horizontal
   position covariance (+) the detectable sector at the camera. The ellipse also holds the
   map error (``P_xy + Sigma_map,xy``: a mapped landmark may sit that far from the true
   one); with an attitude covariance the sector widens by k sigma of the heading per side;
2. preselection: the map's x, y sit in a k-d tree built once; the ball around the region
   is queried, then the exact region test (vectorised half planes); per class a k-d tree
   over the region's landmarks pairs each detection with those near its predicted
   landmark; then the class and the size gate ``|s_det - s_map| <= size_gate_rel s_map +
   size_gate_abs_m + k s_det sigma_r / r`` (k = ellipse_sigma; the last term, beyond the
   brief's gate, is the stereo range error the size inherits: 13 % at 150 m). ``s_det`` is
   the detector's ``w r / f`` rescaled to the box's angular width (a pixel off the axis
   spans cos^2(alpha) less angle) and to the corrected range; ``s_map`` is what a box
   measures of the map landmark from here (``Matcher.apparent_size``);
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
     exceed that of the detection's best other size-gated candidate by ``ambiguity_ratio``;
5. stage-1 false-match check (``consistency.frame_consistency``): reprojection and fix of
   each match against the prior fused with the frame's other fixes (leave-one-out);
6. a second pass (``refine_pass``): when the accepted fixes shrink the horizontal
   position covariance plus the map's at least twofold (a prior sigma above ~0.6 m with
   many fixes), steps 2-5 run again from the position fused with them
   (``refined_position``, common attitude error included), over the same region;
7. position fixes (eq. 6-12) and, from ``min_pnp_landmarks`` matches, a PnP pose fix.

Every detection ends matched or rejected with a ``RejectReason``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from mlla_graph import MllaError
from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config
from mlla_graph.mlla.consistency import chi_square_threshold, frame_consistency
from mlla_graph.mlla.measurement import (
    landmark_in_B,
    measurement_cov_G,
    position_fixes,
    skew_rows,
    state_cov_at_landmark,
    StereoObservations,
    stereo_observations,
)
from mlla_graph.mlla.pnp import PoseFix, solve_pose_pnp
from mlla_graph.mlla.search_region import SearchRegion, search_region
from mlla_graph.stereo import StereoModel
from mlla_graph.types import Detection, Frame, LandmarkClass, Landmarks, PositionFix
from mlla_graph.world.orbital_map import map_covariance

# The second pass runs only when the refined horizontal covariance plus the map's has at
# most this share of the prior's plus the map's trace: below, the gates barely change.
_REFINE_MIN_GAIN = 0.5
# Cost of leaving a detection unassigned in the joint assignment, far above any gated
# -log L, so that an assignment only leaves a detection out when another needs its landmark.
_UNASSIGNED_COST = 1e6


class RejectReason(str, Enum):
    """Why a detection produced no match, in pipeline order (GATE also covers "none near")."""

    PARTIAL = "partial"  # box touches the image border (paper §3.2)
    RANGE = "range"  # no usable stereo range (missing, not positive, nearer than min_range_m)
    NO_CANDIDATE = "no_candidate"  # no map landmark of its class in the search region
    GATE = "gate"  # none near enough, or none inside the 3- and 4-dof chi-square gates
    SIZE = "size"  # the near ones all fail the size gate
    UNMAPPED = "unmapped"  # gated ones are no likelier than an unmapped look-alike
    ASSIGNMENT = "assignment"  # joint assignment gave its eligible candidates to other detections
    AMBIGUITY = "ambiguity"  # chosen / best other likelihood below ambiguity_ratio
    REPROJECTION = "reprojection"  # stage-1 check (reprojection or fix) against the other matches failed


# Reasons as int8 codes inside match_frame; -1 = still a match.
_REASONS = list(RejectReason)
_CODE = {r: np.int8(k) for k, r in enumerate(_REASONS)}
_NO_REASON = np.int8(-1)


@dataclass(frozen=True, eq=False)
class DetectionOutcome:
    """The fate of one detection. Scores refer to the chosen candidate, or for a detection
    rejected at the gate to its best one; NaN where no candidate was scored."""

    index: int  # position in Frame.detections
    detection: Detection
    landmark_id: int = -1  # matched map id, -1 when rejected
    reason: RejectReason | None = None
    n_candidates: int = 0  # map landmarks of its class in the search region
    mahalanobis: float = math.nan  # position Mahalanobis distance of the candidate (eq. 5)
    log_likelihood: float = math.nan  # log of its position density (eq. 5) [log 1/m^3]
    likelihood_ratio: float = math.nan  # chosen / best other candidate, 4D (inf: no other)
    reprojection_px: float = math.nan  # stage-1 reprojection residual
    fix: PositionFix | None = None  # eq. 6-12, for a match

    @property
    def matched(self) -> bool:
        return self.reason is None

    @property
    def likelihood(self) -> float:
        return math.exp(self.log_likelihood)


@dataclass(frozen=True, eq=False)
class FrameMatchResult:
    """All outcomes of one frame; ``fixes`` are the position fixes of the matches."""

    t_s: float
    outcomes: tuple[DetectionOutcome, ...]
    region: SearchRegion
    n_region_landmarks: int  # map landmarks of any class in the search region
    pose_fix: PoseFix | None = None
    refined: bool = False  # the second pass, from the position refined by the first's fixes

    @property
    def fixes(self) -> list[PositionFix]:
        return [o.fix for o in self.outcomes if o.fix is not None]

    @property
    def matched(self) -> list[DetectionOutcome]:
        return [o for o in self.outcomes if o.matched]


def _checked(a, shape: tuple[int, ...], name: str, covariance: bool = False) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    if covariance:
        scale = max(float(np.max(np.abs(arr))), 1e-300)
        if np.max(np.abs(arr - arr.T)) > 1e-9 * scale or np.linalg.eigvalsh(arr)[0] < -1e-9 * scale:
            raise ValueError(f"{name} must be a symmetric positive semi-definite covariance")
    return arr


def refined_position(
    fix_p: np.ndarray,
    fix_cov: np.ndarray,
    w_G: np.ndarray,
    p_BinG: np.ndarray,
    P_pos: np.ndarray,
    P_att: np.ndarray | None,
    P_att_pos: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The position estimate fused with a frame's fixes, for the second matching pass.

    Information form over the prior (``p_BinG``, ``P_pos``) and the fixes (``fix_p``
    (k, 3), ``fix_cov`` (k, 3, 3)), ``P_f = (P^-1 + sum C_i^-1)^-1``. The fixes share the
    attitude error: fix_i - p_true = eps_i - [w_i]_x dtheta (``w_G`` (k, 3): body ->
    landmark in G; dtheta as in ``match_frame``), so to first order, with
    ``M = sum C_i^-1 [w_i]_x`` and ``dp = p_true - estimate``:
    ``cov(dp_f) = P_f + P_f (M P_att M^T + P^-1 P_att_pos^T M^T + M P_att_pos P^-1) P_f``
    and ``E[dtheta dp_f^T] = (P_att_pos P^-1 + P_att M^T) P_f``.
    Returns (p_f, its covariance, its cross-covariance with the attitude or None).
    """
    info_prior = np.linalg.inv(P_pos + 1e-12 * np.eye(3))
    C_inv = np.linalg.inv(fix_cov)
    P_f = np.linalg.inv(info_prior + C_inv.sum(axis=0))
    eta = info_prior @ p_BinG + np.einsum("nij,nj->i", C_inv, fix_p)
    p_f = P_f @ eta
    if P_att is None:
        return p_f, P_f, None
    M = np.sum(C_inv @ skew_rows(w_G), axis=0)
    inner = M @ P_att @ M.T
    cross = (P_att @ M.T) @ P_f
    if P_att_pos is not None:
        inner = inner + info_prior @ P_att_pos.T @ M.T + M @ P_att_pos @ info_prior
        cross = (P_att_pos @ info_prior + P_att @ M.T) @ P_f
    cov = P_f + P_f @ inner @ P_f
    return p_f, 0.5 * (cov + cov.T), cross


class Matcher:
    """MLLA matcher over one orbital map; both estimators call ``match_frame``."""

    def __init__(
        self, landmarks_map: Landmarks, cfg: Config, camera: PinholeCamera | None = None, stereo: StereoModel | None = None
    ):
        """``camera`` and ``stereo`` default to the config's; pass a run's calibration
        (``Dataset.camera``, ``Dataset.stereo``) for recorded data."""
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
        self.cov_map = map_covariance(cfg.orbital_map)
        self._pos = pos
        self._xy = np.ascontiguousarray(pos[:, :2])
        self._cls = np.asarray(landmarks_map.cls, dtype=np.int8)
        self._hsize = hsize
        self._size_xy = np.ascontiguousarray(np.asarray(landmarks_map.size_m, dtype=float)[:, :2])
        self._ids = np.asarray(landmarks_map.id, dtype=np.int64)
        self._tree = cKDTree(self._xy)
        self._gate_d2 = chi_square_threshold(self.cfg.gate_probability, 3)
        self._gate_d2_4 = chi_square_threshold(self.cfg.gate_probability, 4)
        self._size_var_map = cfg.orbital_map.size_sigma_rel**2
        self._log_ambiguity = math.log(self.cfg.ambiguity_ratio)
        self._alt_d2 = self._gate_d2_4 + 2.0 * self._log_ambiguity
        self._unmapped = _unmapped_prior(cfg)
        # Pixel sigma of the box centre implied by the bearing cone (eq. 8), for PnP.
        self._sigma_px = self.camera.focal_px * math.tan(0.5 * self.stereo.bearing_cone_rad) / 3.0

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
        is_rock = self._cls[rows] == LandmarkClass.ROCK
        if is_rock.any():
            rock = rows[is_rock]
            d = self._xy[rock] - p_CinG[:2]
            dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
            # |d x e_x| / |d| = |sin psi|, d_x / |d| = cos psi
            out[is_rock] = np.hypot(self._size_xy[rock, 0] * d[:, 1], self._size_xy[rock, 1] * d[:, 0]) / dist
        return out

    def region_candidates(self, region: SearchRegion) -> np.ndarray:
        """Map row indices inside the region: k-d tree ball, then the exact test."""
        center, radius = region.bounding_circle
        idx = np.asarray(self._tree.query_ball_point(center, radius), dtype=np.intp)
        return idx[region.contains_xy(self._xy[idx])]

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
        prior = (p_BinG, P_pos)
        region = self.search_region(R_BtoG, p_BinG, P_pos, P_att)
        cand = self.region_candidates(region)
        rc = _RegionCandidates.build(region, cand, self._xy, self._cls)
        dec = self._decide(fo, rc, R_BtoG, p_BinG, P_pos, P_att, P_att_pos, prior)
        refined = False
        if self.cfg.refine_pass and len(dec.fix_idx):
            p_ref, P_ref, P_att_pos_ref = refined_position(
                dec.fix_p, dec.fix_cov, fo.w_G[dec.fix_idx], p_BinG, P_pos, P_att, P_att_pos
            )
            map_xy = np.trace(self.cov_map[:2, :2])
            if np.trace(P_ref[:2, :2]) + map_xy <= _REFINE_MIN_GAIN * (np.trace(P_pos[:2, :2]) + map_xy):
                p_BinG, refined = p_ref, True
                dec = self._decide(fo, rc, R_BtoG, p_ref, P_ref, P_att, P_att_pos_ref, prior)
        return self._result(frame, fo, rc, dec, R_BtoG, p_BinG, refined)

    def _observe(self, frame: Frame, R_BtoG: np.ndarray) -> _FrameObs:
        """What the detections say independently of the position estimate: partial and
        range rejections, landmark vectors (eq. 6-12), measurement covariances, sizes."""
        dets = frame.detections
        n = len(dets)
        reason = np.full(n, _NO_REASON, dtype=np.int8)
        obs = stereo_observations(dets, self.camera, self.stereo)
        partial = np.array([d.partial for d in dets], dtype=bool)
        if n:
            partial |= self.camera.touches_border(np.array([d.bbox_px for d in dets], dtype=float))
        reason[partial] = _CODE[RejectReason.PARTIAL]
        reason[~partial & ~obs.valid] = _CODE[RejectReason.RANGE]
        w_B = landmark_in_B(self.camera, obs.p_LinC_m)
        s_det, var_rel = self._sizes(dets, obs)
        cls = np.array([int(d.cls) for d in dets], dtype=np.intp)
        live = reason == _NO_REASON
        log_unmapped = np.full(n, -np.inf)
        if self.cfg.unmapped_test and live.any():
            with np.errstate(divide="ignore"):
                log_unmapped[live] = np.log(self._unmapped_size_density(cls[live], s_det[live], var_rel[live]))
        return _FrameObs(
            dets=dets,
            obs=obs,
            reason=reason,
            live=live,
            w_B=w_B,
            w_G=w_B @ R_BtoG.T,
            cov_meas_G=measurement_cov_G(self.camera, R_BtoG, obs.cov_C_m2),
            s_det=s_det,
            var_rel=var_rel,
            cls=cls,
            log_unmapped=log_unmapped,
        )

    def _decide(self, fo: _FrameObs, rc: _RegionCandidates, R_BtoG, p_BinG, P_pos, P_att, P_att_pos, prior) -> _Decision:
        """One matching pass over the region candidates from the position estimate
        (p_BinG, P_pos): preselection, likelihoods, assignment, ambiguity and the stage-1
        check, which always fuses against ``prior`` (the caller's estimate)."""
        n, live, w_G = len(fo.dets), fo.live, fo.w_G
        reason = fo.reason.copy()
        # Covariance of the landmark predicted from the state and the detection (eq. 5-9).
        S = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        S[live] = state_cov_at_landmark(w_G[live], P_pos, P_att, P_att_pos) + fo.cov_meas_G[live] + self.cov_map
        S4 = self._joint_cov(fo, R_BtoG, S)
        null = self._null_hypothesis(fo, S4)
        p_CinG = p_BinG + R_BtoG @ self.camera.p_CinB_m
        pairs = self._score_pairs(fo, rc, p_CinG, p_BinG + w_G, S, np.linalg.inv(S4), null, reason)
        chosen = self._assign(pairs, n)
        ratio = self._ambiguity(pairs, chosen, reason)

        # Stage-1 consistency of the surviving matches against the frame's other fixes.
        acc = np.flatnonzero(reason == _NO_REASON)
        rows = pairs.row[chosen[acc]]
        fix_p = self._pos[rows] - w_G[acc]  # eq. 6
        fix_cov = fo.cov_meas_G[acc] + self.cov_map  # eq. 6-9
        reproj = np.full(n, np.nan)
        ok = np.zeros(len(acc), dtype=bool)
        if len(acc):
            # The attitude error moves a landmark's reprojection and its fix by [w]_x dtheta.
            att = np.zeros((len(acc), 3, 3))
            if P_att is not None:
                Wx = skew_rows(w_G[acc])
                att = Wx @ P_att @ Wx.transpose(0, 2, 1)
            cov_points = self.cov_map + att
            ok, reproj[acc] = frame_consistency(
                self.camera,
                R_BtoG,
                *prior,
                fix_p,
                fix_cov + att,
                self._pos[rows],
                cov_points,
                fo.obs.center_px[acc],
                fo.obs.p_LinC_m[acc],
                self.cfg.reprojection_gate_px,
                self.cfg.gate_probability,
            )
            reason[acc[~ok]] = _CODE[RejectReason.REPROJECTION]
        # Scores of the chosen candidate, or of the best one where none was chosen.
        d2 = np.where(chosen >= 0, pairs.d2[chosen] if len(pairs.d2) else np.nan, pairs.best_d2)
        log_lik = -0.5 * (3.0 * math.log(2.0 * math.pi) + np.linalg.slogdet(S)[1] + d2)
        return _Decision(
            pairs=pairs, chosen=chosen, reason=reason, d2=d2, log_lik=log_lik, ratio=ratio, reproj=reproj,
            fix_idx=acc[ok], fix_p=fix_p[ok], fix_cov=fix_cov[ok],
        )

    def _result(
        self, frame: Frame, fo: _FrameObs, rc: _RegionCandidates, dec: _Decision, R_BtoG, p_BinG, refined: bool
    ) -> FrameMatchResult:
        """Outcomes, position fixes (eq. 6-12) and the PnP pose fix."""
        keep = dec.fix_idx
        rows_k = dec.pairs.row[dec.chosen[keep]]
        fixes = dict(zip(keep.tolist(), position_fixes(
            frame.t_s, self._pos[rows_k], fo.w_B[keep], R_BtoG, fo.cov_meas_G[keep], self.cov_map, self._ids[rows_k]
        )))
        pose_fix = None
        if len(keep) >= self.cfg.min_pnp_landmarks:
            pose_fix = solve_pose_pnp(
                frame.t_s,
                self.camera,
                self._pos[rows_k],
                fo.obs.center_px[keep],
                self._ids[rows_k],
                self.cov_map,
                self._sigma_px,
                R_BtoG,
                p_BinG,
                self.cfg.gate_probability,
            )
        reason, chosen = dec.reason, dec.chosen
        outcomes = tuple(
            DetectionOutcome(
                index=i,
                detection=fo.dets[i],
                landmark_id=int(self._ids[dec.pairs.row[chosen[i]]]) if reason[i] == _NO_REASON else -1,
                reason=None if reason[i] == _NO_REASON else _REASONS[reason[i]],
                n_candidates=int(dec.pairs.n_class[i]),
                mahalanobis=float(np.sqrt(dec.d2[i])),
                log_likelihood=float(dec.log_lik[i]),
                likelihood_ratio=float(dec.ratio[i]),
                reprojection_px=float(dec.reproj[i]),
                fix=fixes.get(i),
            )
            for i in range(len(fo.dets))
        )
        return FrameMatchResult(
            t_s=frame.t_s, outcomes=outcomes, region=rc.region, n_region_landmarks=len(rc.rows),
            pose_fix=pose_fix, refined=refined,
        )

    def _sizes(self, dets, obs) -> tuple[np.ndarray, np.ndarray]:
        """Detected sizes rescaled to the box's angular width and the corrected range (n,),
        and their relative variance without the map's size error (n,) (module docstring,
        step 4)."""
        c = self.cfg
        n = len(dets)
        raw = np.array([d.range_m for d in dets], dtype=float)
        box = np.array([d.bbox_px for d in dets], dtype=float).reshape(n, 4)
        width_px = box[:, 2] - box[:, 0]
        is_rock = np.array([d.cls is LandmarkClass.ROCK for d in dets], dtype=bool)
        # The detector's size w r / f takes the box width as an angle w / f; off the axis a
        # pixel spans less angle (u = f tan(alpha)), by cos^2(alpha): 18 % at the image
        # edge. Rescale to the box's true angular width, and to the corrected range.
        f, cx = self.camera.focal_px, self.camera.cx_px
        angle = np.arctan((box[:, 2] - cx) / f) - np.arctan((box[:, 0] - cx) / f)
        to_angular = np.where(width_px > 0, angle * f / np.where(width_px > 0, width_px, 1.0), 1.0)
        s_det = np.array([d.size_m for d in dets], dtype=float) * obs.range_m / raw * to_angular
        var_rel = (
            np.where(is_rock, c.size_sigma_rel_rock, c.size_sigma_rel_crater) ** 2
            + 2.0 * c.box_edge_sigma_px**2 / np.maximum(width_px, 1.0) ** 2
            + (obs.sigma_range_m / obs.range_m) ** 2
        )
        return s_det, var_rel

    def _joint_cov(self, fo: _FrameObs, R_BtoG: np.ndarray, S: np.ndarray) -> np.ndarray:
        """4x4 covariances (n, 4, 4) of [position, size]: the size shares the range error
        with the position along the ray (cross term sigma_r^2 (s / r) v_G)."""
        obs, live, n = fo.obs, fo.live, len(fo.dets)
        S4 = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        S4[:, :3, :3] = S
        v_G = obs.bearing_C @ (R_BtoG @ self.camera.R_CtoB).T
        cross = (obs.sigma_range_m**2 * fo.s_det / obs.range_m)[:, None] * v_G
        S4[live, :3, 3] = cross[live]
        S4[live, 3, :3] = cross[live]
        S4[live, 3, 3] = (fo.s_det**2 * (fo.var_rel + self._size_var_map))[live]
        return S4

    def _score_pairs(self, fo: _FrameObs, rc: _RegionCandidates, p_CinG, p_pred, S, S4_inv, null: _Null, reason) -> _Pairs:
        """The (detection, candidate) pairs of the frame that pass class and size gates,
        scored at once; a pair is eligible ("gated") inside both chi-square gates and when
        likelier than the unmapped hypothesis ``null``. Sets NO_CANDIDATE / SIZE / GATE /
        UNMAPPED in ``reason``.

        Only region candidates within ``sqrt(_alt_d2 lambda_max(S_xy))`` of a detection's
        predicted landmark are paired (a k-d tree over the region's landmarks): farther
        ones have d^2 > _alt_d2, so they can neither be gated nor make a choice ambiguous.
        SIZE thus means that the candidates near enough all fail the size gate."""
        c = self.cfg
        n, live, s_det, obs, det_cls = len(fo.dets), fo.live, fo.s_det, fo.obs, fo.cls
        cand = rc.rows
        n_class = np.where(live, np.bincount(self._cls[cand], minlength=len(LandmarkClass))[det_cls], 0)
        a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        lam_max = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b)
        radius = np.sqrt(self._alt_d2 * lam_max)
        dets_k, rows_k = [np.zeros(0, np.intp)], [np.zeros(0, np.intp)]
        for k, (rows, tree) in rc.by_cls.items():
            li = np.flatnonzero(live & (det_cls == k))
            if len(li):
                near = tree.query_ball_point(p_pred[li, :2], radius[li])
                dets_k.append(np.repeat(li, [len(x) for x in near]))
                rows_k.append(rows[np.concatenate(near).astype(np.intp)])
        det = np.concatenate(dets_k)
        order = np.argsort(det, kind="stable")  # pairs grouped by detection, ascending
        det, row = det[order], np.concatenate(rows_k)[order]
        n_near = np.bincount(det, minlength=n)
        S_inv = np.linalg.inv(S)
        s_map = self.apparent_size(row, p_CinG)
        margin = c.ellipse_sigma * s_det * obs.sigma_range_m / obs.range_m
        keep = np.abs(s_det[det] - s_map) <= c.size_gate_rel * s_map + c.size_gate_abs_m + margin[det]
        det, row = det[keep], row[keep]
        r4 = np.empty((len(det), 4))
        r4[:, :3] = self._pos[row] - p_pred[det]
        r4[:, 3] = s_map[keep] - s_det[det]
        d2 = np.einsum("ni,nij,nj->n", r4[:, :3], S_inv[det], r4[:, :3])
        # The 4D distance is at least the 3D one: beyond _alt_d2 a pair can neither pass the
        # 4D gate nor be an alternative that makes a gated choice ambiguous; left at inf.
        near = np.flatnonzero(d2 <= self._alt_d2)
        d2_4 = np.full(len(det), np.inf)
        d2_4[near] = np.einsum("ni,nij,nj->n", r4[near], S4_inv[det[near]], r4[near])
        gated = (d2 <= self._gate_d2) & (d2_4 <= self._gate_d2_4)
        n_size = np.bincount(det, minlength=n)
        n_inside = np.bincount(det[gated], minlength=n)
        g = np.flatnonzero(gated)
        r3 = r4[g][:, _XYS]
        log_match = null.log_norm[det[g]] - 0.5 * np.einsum("ni,nij,nj->n", r3, null.cov_inv[det[g]], r3)
        gated[g[log_match < null.log_threshold[det[g]]]] = False
        n_gated = np.bincount(det[gated], minlength=n)
        reason[live & (n_class == 0)] = _CODE[RejectReason.NO_CANDIDATE]
        reason[live & (n_class > 0) & (n_near == 0)] = _CODE[RejectReason.GATE]
        reason[live & (n_near > 0) & (n_size == 0)] = _CODE[RejectReason.SIZE]
        reason[live & (n_size > 0) & (n_inside == 0)] = _CODE[RejectReason.GATE]
        reason[live & (n_inside > 0) & (n_gated == 0)] = _CODE[RejectReason.UNMAPPED]
        # Pairs are grouped by detection (ascending): per-detection minima by reduceat.
        has = np.flatnonzero(n_size)
        start = np.searchsorted(det, has)
        best_d2 = np.full(n, np.nan)
        if len(has):
            best_d2[has] = np.minimum.reduceat(d2, start)
        return _Pairs(
            det=det, row=row, d2=d2, d2_4=d2_4, gated=gated, n_class=n_class, best_d2=best_d2, start=start
        )

    def _assign(self, pairs: _Pairs, n: int) -> np.ndarray:
        """Chosen pair per detection (n,), -1 for none, among the gated pairs: the 4D most
        likely each, or, with joint_assignment, the most detections assigned with no map
        row used twice and, among those assignments, the least total 4D -log L."""
        chosen = np.full(n, -1, dtype=np.intp)
        g = np.flatnonzero(pairs.gated)
        if not len(g):
            return chosen
        if not self.cfg.joint_assignment:
            g = g[np.lexsort((pairs.d2_4[g], pairs.det[g]))]
            first = np.r_[True, pairs.det[g][1:] != pairs.det[g][:-1]]
            chosen[pairs.det[g[first]]] = g[first]
            return chosen
        dets, r = np.unique(pairs.det[g], return_inverse=True)
        rows, cidx = np.unique(pairs.row[g], return_inverse=True)
        m, k = len(dets), len(rows)
        cost = np.full((m, k + m), np.inf)
        cost[np.arange(m), k + np.arange(m)] = _UNASSIGNED_COST
        cost[r, cidx] = 0.5 * pairs.d2_4[g]
        pair_of = np.full((m, k), -1, dtype=np.intp)
        pair_of[r, cidx] = g
        for rr, cc in zip(*linear_sum_assignment(cost)):
            if cc < k:
                chosen[dets[rr]] = pair_of[rr, cc]
        return chosen

    def _ambiguity(self, pairs: _Pairs, chosen: np.ndarray, reason: np.ndarray) -> np.ndarray:
        """Likelihood ratio of each chosen pair to the detection's best other size-gated
        candidate (4D); sets ASSIGNMENT / AMBIGUITY in ``reason``. Returns the ratios (n,)."""
        n = len(chosen)
        ratio = np.full(n, np.nan)
        reason[(reason == _NO_REASON) & (chosen < 0)] = _CODE[RejectReason.ASSIGNMENT]
        has = np.flatnonzero(chosen >= 0)
        if not len(has):
            return ratio
        others = pairs.d2_4.copy()
        others[chosen[has]] = np.inf
        alt = np.minimum.reduceat(others, pairs.start)  # per detection with pairs
        alt = alt[np.searchsorted(pairs.det[pairs.start], has)]
        log_ratio = 0.5 * (alt - pairs.d2_4[chosen[has]])
        ratio[has] = np.exp(np.minimum(log_ratio, 700.0))
        reason[has[log_ratio < self._log_ambiguity]] = _CODE[RejectReason.AMBIGUITY]
        return ratio

    def _null_hypothesis(self, fo: _FrameObs, S4: np.ndarray) -> _Null:
        """The unmapped hypothesis per detection (beyond the paper): the detection shows a
        landmark too small for the map. A candidate must be ``ambiguity_ratio`` times
        likelier: its Gaussian density in (x, y, size) [1/(m^2 m)] (the 4D covariance's
        marginal; the height is left to the gates) against the density of unmapped
        landmarks of the class at the detected size (``_unmapped_size_density``)."""
        C = S4[:, _XYS][:, :, _XYS]
        return _Null(
            cov_inv=np.linalg.inv(C),
            log_norm=-0.5 * np.linalg.slogdet(2.0 * math.pi * C)[1],
            log_threshold=fo.log_unmapped + self._log_ambiguity,
        )

    def _unmapped_size_density(self, cls: np.ndarray, s_det: np.ndarray, var_rel: np.ndarray) -> np.ndarray:
        """Density [1/(m^2 m)] of unmapped landmarks of each class seen with size s_det:
        the differential size-frequency law below the map's size limit, convolved with the
        detected size's relative sigma (trapezoid rule on the tabulated sizes)."""
        out = np.zeros(len(cls))
        for c, (D, w_n) in self._unmapped.items():
            sel = cls == c
            if not sel.any():
                continue
            sd = np.sqrt(var_rel[sel])[:, None] * D[None, :]
            z = (s_det[sel][:, None] - D[None, :]) / sd
            out[sel] = np.sum(w_n * np.exp(-0.5 * z * z) / (math.sqrt(2.0 * math.pi) * sd), axis=1)
        return out


def _unmapped_prior(cfg: Config, n_grid: int = 33) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per class, sizes D (K,) and quadrature weight x differential density n(D) (K,)
    [1/m^2] of the landmarks too small for the orbital map, from the scene's
    size-frequency laws: craters N(>=D) = c D^-k on [min_diameter, map limit) split by the
    rimmed fraction, rocks N(>=s) = rho (s / s_min)^-k on [min_size, map limit)."""
    cc, rc, om = cfg.craters, cfg.rocks, cfg.orbital_map
    laws = {
        int(LandmarkClass.CRATER_RIMMED): (cc.min_diameter_m, om.min_crater_diameter_m,
                                           cc.equilibrium_coeff_per_m2 * cc.density_fraction * cc.rimmed_fraction, cc.slope_index),
        int(LandmarkClass.CRATER_FLAT): (cc.min_diameter_m, om.min_crater_diameter_m,
                                         cc.equilibrium_coeff_per_m2 * cc.density_fraction * (1.0 - cc.rimmed_fraction), cc.slope_index),
        int(LandmarkClass.ROCK): (rc.min_size_m, om.min_rock_size_m, rc.density_per_m2 * rc.min_size_m**rc.slope_index, rc.slope_index),
    }
    out = {}
    for c, (lo, hi, coeff, k) in laws.items():
        if hi <= lo or coeff <= 0:
            continue
        # Trapezoid rule in ln D (exact to O(du^2) for a power law): dD = D du.
        D = np.geomspace(lo, hi, n_grid)
        w = np.full(n_grid, math.log(hi / lo) / (n_grid - 1))
        w[[0, -1]] *= 0.5
        out[c] = (D, w * D * coeff * k * D ** (-k - 1.0))
    return out


_XYS = [0, 1, 3]  # x, y and size within [x, y, z, size]


@dataclass(frozen=True, eq=False)
class _FrameObs:
    """A frame's detections as the matcher sees them, independent of the position estimate."""

    dets: tuple[Detection, ...]
    obs: StereoObservations
    reason: np.ndarray  # (n,) int8: PARTIAL / RANGE codes, else _NO_REASON
    live: np.ndarray  # (n,) bool: neither partial nor without range
    w_B: np.ndarray  # (n, 3) body -> landmark in B (eq. 6, 12)
    w_G: np.ndarray  # (n, 3) the same in G with the estimated attitude
    cov_meas_G: np.ndarray  # (n, 3, 3) measurement covariance in G (eq. 7-8)
    s_det: np.ndarray  # (n,) detected size, angular-width and range corrected [m]
    var_rel: np.ndarray  # (n,) its relative variance, without the map's size error
    cls: np.ndarray  # (n,) class values
    log_unmapped: np.ndarray  # (n,) log density of unmapped look-alikes, -inf when none or off


@dataclass(frozen=True, eq=False)
class _Decision:
    """One matching pass over a frame."""

    pairs: _Pairs
    chosen: np.ndarray  # (n,) chosen pair per detection, -1 for none
    reason: np.ndarray  # (n,) int8 reason codes, _NO_REASON for a match
    d2: np.ndarray  # (n,) position Mahalanobis^2 of the chosen (or best) candidate
    log_lik: np.ndarray  # (n,) its position log-likelihood (eq. 5)
    ratio: np.ndarray  # (n,) likelihood ratio to the best alternative
    reproj: np.ndarray  # (n,) reprojection residual [px]
    fix_idx: np.ndarray  # (k,) detections matched after the stage-1 check
    fix_p: np.ndarray  # (k, 3) their position fixes (eq. 6)
    fix_cov: np.ndarray  # (k, 3, 3) and covariances (eq. 6-9)


@dataclass(frozen=True, eq=False)
class _RegionCandidates:
    """The frame's search region, the map rows inside it, and per class those rows with a
    k-d tree over their x, y."""

    region: SearchRegion
    rows: np.ndarray
    by_cls: dict[int, tuple[np.ndarray, cKDTree]]

    @staticmethod
    def build(region: SearchRegion, rows: np.ndarray, xy: np.ndarray, cls: np.ndarray) -> _RegionCandidates:
        by_cls = {}
        for k in np.unique(cls[rows]).tolist():
            r = rows[cls[rows] == k]
            by_cls[k] = (r, cKDTree(xy[r]))
        return _RegionCandidates(region, rows, by_cls)


@dataclass(frozen=True, eq=False)
class _Null:
    """Per detection: the (x, y, size) marginal of its 4D covariance, inverted, with its
    Gaussian log normaliser, and the log density a candidate must reach (unmapped test)."""

    cov_inv: np.ndarray  # (n, 3, 3)
    log_norm: np.ndarray  # (n,)
    log_threshold: np.ndarray  # (n,) log(ambiguity_ratio * unmapped density), -inf when off


@dataclass(frozen=True, eq=False)
class _Pairs:
    """Scored (detection, map row) pairs of one frame, after the class and size gates."""

    det: np.ndarray  # (m,) detection index
    row: np.ndarray  # (m,) map row
    d2: np.ndarray  # (m,) position Mahalanobis^2 (3 dof)
    d2_4: np.ndarray  # (m,) position + size Mahalanobis^2 (4 dof)
    gated: np.ndarray  # (m,) inside both chi-square gates
    n_class: np.ndarray  # (n,) candidates of the detection's class in the region
    best_d2: np.ndarray  # (n,) smallest d2 per detection, NaN without pairs
    start: np.ndarray  # first pair of each detection that has pairs (ascending)


@dataclass(frozen=True)
class MatchStats:
    """True/false match counts over frames, by ``Detection.true_id`` (evaluation only; map
    ids equal the true landmark ids). "Full view" means not rejected as partial."""

    n_detections: int
    n_mapped: int  # full-view detections of landmarks present in the map
    n_absent: int  # full-view detections of landmarks absent from the map (or false positives)
    n_matched: int
    n_correct: int  # matched to the landmark it shows
    n_absent_matched: int
    reasons: dict[str, int]  # rejections by reason value

    @property
    def precision(self) -> float:
        return self.n_correct / self.n_matched if self.n_matched else math.nan

    @property
    def recall(self) -> float:
        """Share of full-view detections of mapped landmarks matched to the right one."""
        return self.n_correct / self.n_mapped if self.n_mapped else math.nan

    @property
    def absent_rejection_rate(self) -> float:
        return 1.0 - self.n_absent_matched / self.n_absent if self.n_absent else math.nan


def match_statistics(
    results: Iterable[FrameMatchResult], map_ids: np.ndarray, max_range_m: float | None = None
) -> MatchStats:
    """Count true and false matches of ``results`` against the map's ids, optionally only
    over detections whose raw stereo range is at most ``max_range_m``."""
    ids = np.asarray(map_ids)
    outcomes = [o for r in results for o in r.outcomes if max_range_m is None or o.detection.range_m <= max_range_m]
    in_map = np.isin(np.array([o.detection.true_id for o in outcomes], dtype=np.int64), ids)
    full = np.array([o.reason is not RejectReason.PARTIAL for o in outcomes], dtype=bool)
    matched = np.array([o.matched for o in outcomes], dtype=bool)
    correct = np.array([o.matched and o.landmark_id == o.detection.true_id for o in outcomes], dtype=bool)
    return MatchStats(
        n_detections=len(outcomes),
        n_mapped=int(np.sum(full & in_map)),
        n_absent=int(np.sum(full & ~in_map)),
        n_matched=int(matched.sum()),
        n_correct=int(correct.sum()),
        n_absent_matched=int(np.sum(matched & ~in_map)),
        reasons=dict(Counter(o.reason.value for o in outcomes if o.reason is not None)),
    )
