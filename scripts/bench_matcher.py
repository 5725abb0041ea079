"""Benchmark: MLLA matcher cost per detection and memory against the map size.

    .venv/bin/python scripts/bench_matcher.py [--sizes 1000 10000 100000 1000000] [--frames 40] [--seed 0]
        [--scenario-repeat 3] [--no-scenario]

Maps of N landmarks at a constant density (0.02 per m^2, the paper scene's mapped craters
>= 2 m and rocks >= 1 m), so the area grows with N and the landmarks near the rover stay
the same. Per map: frames at random poses in the inner part of the map; each frame
detects the mapped landmarks in view (up to --max-detections, with box, stereo and map
noise) plus one false positive; the prior is the true pose with a 1 m sigma covariance.
The map holds no unmapped small landmarks, but the matcher still assumes the lunar
size-frequency law (unmapped test), so small far craters are rejected as it would on the
Moon.
Times ``Matcher.match_frame`` (search region, preselection, likelihood, assignment,
consistency check and fixes; detection generation excluded) and the building of every
``DetectionOutcome``, best of --repeat runs. The PnP pose fix is solved on first read of
``FrameMatchResult.pose_fix``, after the timed loop (the EKF with map-error states never
reads it).
Memory: tracemalloc peak of building the matcher, and of matching above what the built
matcher holds (Python and numpy allocations), and the process RSS growth over both.

The paper scenario (``simulate(Config(), seed)``, 244 s, 5 Hz frames): every frame is
matched once from its ground-truth pose with a 5 cm / 0.05 deg covariance, as the
estimators call ``Matcher.match_frame``; per-frame times (p50, p99) and the total per
traverse, best of --scenario-repeat runs, also with every ``DetectionOutcome`` built (the
result builds them on first access).

Prints markdown tables and replaces the "## Matcher" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import machine_line, replace_section  # noqa: E402

import numpy as np  # noqa: E402
import psutil  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from mlla_graph.camera import PinholeCamera  # noqa: E402
from mlla_graph.config import Config  # noqa: E402
from mlla_graph.geometry import exp_so3, quat_to_matrix  # noqa: E402
from mlla_graph.mlla import Matcher  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402
from mlla_graph.stereo import StereoModel  # noqa: E402
from mlla_graph.types import Detection, Frame, LandmarkClass, Landmarks  # noqa: E402
from mlla_graph.world.orbital_map import map_covariance  # noqa: E402

DENSITY_PER_M2 = 0.02
ROCK_FRACTION = 0.018  # rocks >= 1 m among mapped landmarks at the paper's densities


def make_map(rng, n: int, cfg: Config) -> tuple[Landmarks, np.ndarray, float]:
    """Map landmarks (with map error), their true positions, and the map side [m]."""
    side = math.sqrt(n / DENSITY_PER_M2)
    xy = rng.uniform(-0.5 * side, 0.5 * side, (n, 2))
    is_rock = rng.random(n) < ROCK_FRACTION
    u = rng.random(n)
    D = (2.0**-2 - u * (2.0**-2 - 30.0**-2)) ** -0.5
    s = (1.0**-2.5 - u * (1.0**-2.5 - 3.0**-2.5)) ** -0.4
    size = np.where(is_rock[:, None], np.column_stack([s, 0.8 * s, 0.6 * s]), np.column_stack([D, D, 0 * D]))
    cls = np.where(is_rock, LandmarkClass.ROCK, np.where(rng.random(n) < 0.5, LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT))
    true_pos = np.column_stack([xy, np.where(is_rock, 0.2 * size[:, 2], 0.0)])
    err = rng.multivariate_normal(np.zeros(3), map_covariance(cfg.orbital_map), n)
    lm = Landmarks(id=np.arange(n, dtype=np.int64), cls=cls.astype(np.int8), position_m=true_pos + err, size_m=size)
    return lm, true_pos, side


def make_frame(rng, lm: Landmarks, true_pos, tree, camera, stereo, R, p, max_det: int) -> Frame:
    """Detections of the mapped landmarks in view: the box spans the landmark's extent
    across the line of sight (crater diameter, rock ellipsoid width), projected, with
    0.5 px edge noise; raw stereo range along the box-centre bearing; size w r / f."""
    near = np.asarray(tree.query_ball_point(p[:2], 150.0), dtype=np.intp)
    near = near[camera.world_to_camera(true_pos[near], R, p)[:, 2] > 2.0]
    _, p_CinG = camera.pose_in_G(R, p)
    d = true_pos[near, :2] - p_CinG[:2]
    psi = np.arctan2(d[:, 1], d[:, 0])
    size = lm.size_m[near]
    across = np.where(lm.cls[near] == LandmarkClass.ROCK, np.hypot(size[:, 0] * np.sin(psi), size[:, 1] * np.cos(psi)), size[:, 0])
    side = 0.5 * across[:, None] * np.column_stack([-np.sin(psi), np.cos(psi), np.zeros(len(near))])
    ends = np.stack([true_pos[near] + side, true_pos[near] - side], axis=1)
    uv = camera.project(camera.world_to_camera(ends.reshape(-1, 3), R, p)).reshape(-1, 2, 2)
    p_C = camera.world_to_camera(true_pos[near], R, p)
    rng_m = np.linalg.norm(p_C, axis=1)
    u0, u1 = np.min(uv[:, :, 0], axis=1), np.max(uv[:, :, 0], axis=1)
    v = np.mean(uv[:, :, 1], axis=1)
    ok = (u0 > 1) & (u1 < camera.width_px - 1) & (v > 5) & (v < camera.height_px - 5)
    ok &= (u1 - u0 >= 3.0) & (rng_m <= 120.0)
    sel = np.flatnonzero(ok)
    if len(sel) > max_det:
        sel = rng.choice(sel, max_det, replace=False)
    box = np.column_stack([u0[sel], v[sel] - 2, u1[sel], v[sel] + 2]) + rng.normal(0.0, 0.5, (len(sel), 4))
    center = np.column_stack([0.5 * (box[:, 0] + box[:, 2]), 0.5 * (box[:, 1] + box[:, 3])])
    vz = camera.bearing_C(center)[:, 2]
    r_raw = stereo.measure_depth(rng_m[sel] * vz, rng) / vz
    size_det = (box[:, 2] - box[:, 0]) * r_raw / camera.focal_px
    dets = [
        Detection(LandmarkClass(int(lm.cls[near[j]])), tuple(box[k]), 0.9, float(r_raw[k]), float(size_det[k]), False, int(lm.id[near[j]]))
        for k, j in enumerate(sel)
    ]
    dets.append(Detection(LandmarkClass.CRATER_FLAT, (300.0, 300.0, 320.0, 304.0), 0.5, 30.0, 1.1, False, -1))
    return Frame(t_s=0.0, detections=tuple(dets))


def bench_size(n: int, args, cfg: Config) -> list[dict]:
    """One map size: rows for the default matcher and for a single pass (refine_pass off)."""
    rng = np.random.default_rng([args.seed, n])
    camera, stereo = PinholeCamera.from_config(cfg.camera), StereoModel.from_config(cfg)
    lm, true_pos, side = make_map(rng, n, cfg)
    tree = cKDTree(true_pos[:, :2])
    poses = []
    for _ in range(args.frames):
        R = exp_so3(np.r_[rng.normal(0, 0.01, 2), rng.uniform(-np.pi, np.pi)])
        poses.append((R, np.r_[rng.uniform(-0.3 * side, 0.3 * side, 2), 0.875]))
    frames = [make_frame(rng, lm, true_pos, tree, camera, stereo, R, p, args.max_detections) for R, p in poses]
    n_det = sum(len(f.detections) for f in frames)
    P_pos, P_att = np.eye(3), np.diag(np.radians([0.05, 0.05, 0.2]) ** 2)

    proc = psutil.Process()
    rss0 = proc.memory_info().rss
    tracemalloc.start()
    t0 = time.perf_counter()
    matcher = Matcher(lm, cfg)
    t_build = time.perf_counter() - t0
    held, peak_build = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    for f, (R, p) in zip(frames, poses):
        matcher.match_frame(f, R, p, P_pos, P_att)
    peak_match = tracemalloc.get_traced_memory()[1] - held  # above what the matcher holds
    tracemalloc.stop()
    rss_growth = proc.memory_info().rss - rss0

    rows = []
    single = cfg.model_copy(update={"mlla": cfg.mlla.model_copy(update={"refine_pass": False})})
    for label, m in (("default", matcher), ("single pass", Matcher(lm, single))):
        best = math.inf
        for _ in range(args.repeat):
            gc.collect()
            gc.disable()  # as timeit does
            t0 = time.perf_counter()
            results = [m.match_frame(f, R, p, P_pos, P_att) for f, (R, p) in zip(frames, poses)]
            for r in results:
                r.outcomes  # noqa: B018 (built on first access; timed too)
            best = min(best, time.perf_counter() - t0)
            gc.enable()
        matched = sum(len(r.matched) for r in results)
        correct = sum(o.landmark_id == o.detection.true_id for r in results for o in r.matched)
        rows.append({
            "n": n,
            "pipeline": label,
            "side_km": side / 1000.0,
            "build_ms": 1e3 * t_build,
            "us_per_det": 1e6 * best / n_det,
            "det_per_frame": n_det / len(frames),
            "region": np.mean([r.n_region_landmarks for r in results]),
            "matched": matched / n_det,
            "precision": correct / max(matched, 1),
            "pnp": sum(r.pose_fix is not None for r in results) / len(results),
            "peak_build_mb": peak_build / 1e6,
            "peak_match_mb": peak_match / 1e6,
            "rss_mb": rss_growth / 1e6,
        })
    return rows


def bench_scenario(args, cfg: Config) -> dict:
    """The paper scenario: per-frame ``match_frame`` times from the ground-truth poses."""
    ds = simulate(cfg, args.seed).dataset
    gt, frames = ds.groundtruth, ds.frames  # ground truth sampled at the frame times
    matcher = Matcher(ds.map_landmarks, cfg, camera=ds.camera, stereo=ds.stereo)
    R_BtoG = quat_to_matrix(gt.q_BtoG)
    P_pos, P_att = np.eye(3) * 0.05**2, np.eye(3) * np.radians(0.05) ** 2
    best = None
    for _ in range(args.scenario_repeat):
        times, outcomes_s = np.empty(len(frames)), 0.0
        gc.collect()
        gc.disable()
        for k, frame in enumerate(frames):
            t0 = time.perf_counter()
            result = matcher.match_frame(frame, R_BtoG[k], gt.p_BinG_m[k], P_pos, P_att)
            t1 = time.perf_counter()
            result.outcomes  # noqa: B018 (built on first access)
            outcomes_s += time.perf_counter() - t1
            times[k] = t1 - t0
        gc.enable()
        if best is None or times.sum() < best[0].sum():
            best = (times, outcomes_s)
    times, outcomes_s = best
    return {
        "frames": len(frames),
        "duration_s": frames[-1].t_s - frames[0].t_s,
        "det_per_frame": np.mean([len(f.detections) for f in frames]),
        "p50_ms": 1e3 * np.percentile(times, 50),
        "p99_ms": 1e3 * np.percentile(times, 99),
        "total_s": times.sum(),
        "total_outcomes_s": times.sum() + outcomes_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--max-detections", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario-repeat", type=int, default=3)
    ap.add_argument("--no-scenario", action="store_true", help="leave out the paper scenario")
    ap.add_argument("--no-write", action="store_true", help="print only, leave BENCHMARKS.md alone")
    args = ap.parse_args()
    cfg = Config()
    rows = [row for n in args.sizes for row in bench_size(n, args, cfg)]
    head = (
        "| map landmarks | pipeline | map side [km] | build [ms] | us / detection | detections / frame | "
        "landmarks in region | matched | precision | frames with PnP | peak build [MB] | peak match, above held [MB] | "
        "RSS growth [MB] |\n"
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [
        f"| {r['n']:,} | {r['pipeline']} | {r['side_km']:.2f} | {r['build_ms']:.1f} | {r['us_per_det']:.1f} | "
        f"{r['det_per_frame']:.1f} | {r['region']:.0f} | {r['matched']:.3f} | {r['precision']:.3f} | {r['pnp']:.2f} | "
        f"{r['peak_build_mb']:.1f} | {r['peak_match_mb']:.1f} | {r['rss_mb']:.0f} |"
        for r in rows
    ]
    table = head + "\n" + "\n".join(lines)
    scenario = ""
    if not args.no_scenario:
        sc = bench_scenario(args, cfg)
        scenario = (
            f"\n\nPaper scenario (`simulate(Config(), {args.seed})`, {sc['duration_s']:.0f} s traverse): every frame "
            "matched once from its ground-truth pose, P_pos = (5 cm)^2 I, P_att = (0.05 deg)^2 I, best of "
            f"{args.scenario_repeat}; the outcomes are built on first access, so the last column adds building them "
            "all (as `estimators.base.outcome_counts` does by iterating them).\n\n"
            "| frames | detections / frame | p50 [ms / frame] | p99 [ms / frame] | total per traverse [s] | "
            "x real time | total with all outcomes built [s] |\n"
            "|---:|---:|---:|---:|---:|---:|---:|\n"
            f"| {sc['frames']} | {sc['det_per_frame']:.1f} | {sc['p50_ms']:.2f} | {sc['p99_ms']:.2f} | "
            f"{sc['total_s']:.2f} | {sc['duration_s'] / sc['total_s']:.0f} | {sc['total_outcomes_s']:.2f} |"
        )
    cmd = "`.venv/bin/python scripts/bench_matcher.py" + ("" if len(sys.argv) == 1 else " " + " ".join(sys.argv[1:])) + "`"
    body = (
        f"Command: {cmd}  \nMachine: {machine_line()}\n\n"
        f"Constant density ({DENSITY_PER_M2} mapped landmarks per m^2, the area grows with the count); "
        f"{args.frames} frames per map at random poses, prior sigma 1 m (attitude 0.05/0.05/0.2 deg), up to "
        f"{args.max_detections} detections of mapped landmarks + 1 false positive per frame. Time per detection "
        "covers the whole `Matcher.match_frame` (search region, grid preselection, likelihood, unmapped test, "
        "joint assignment, ambiguity, consistency check, fixes; the PnP pose fix is solved on first read, outside "
        "the timing) and building every outcome, best of "
        f"{args.repeat} (garbage collector off while timed); \"default\" runs the second pass from the refined position when the fixes shrink the horizontal "
        "covariance plus the map's twofold (every frame here), \"single pass\" is `refine_pass: false`. The map has no small "
        "unmapped landmarks, but the matcher assumes the lunar size-frequency law, so small far craters are "
        "rejected as on the Moon. Memory (default pipeline): tracemalloc peaks (Python and numpy) and the RSS "
        f"growth. The machine is shared: repeated runs vary by ~20 %.\n\n{table}"
        f"{scenario}"
    )
    print(body)
    if not args.no_write:
        replace_section("Matcher", body)


if __name__ == "__main__":
    main()
