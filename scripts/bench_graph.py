"""Benchmark: the GTSAM factor graph on the paper scenario, online (iSAM2) and batch (LM).

    .venv/bin/python scripts/bench_graph.py [--config C] [--seed S]

For each MLLA mode (off, relative, absolute): accuracy (RMSE, NEES), the online real-time
factor and keyframe latencies, the batch smoother's time; a plain GTSAM IMU-only iSAM2
loop over the same keyframes in the same run, so the cost of VO + MLLA + marginals shows
as a ratio; and the noise-free recovery error. Prints a markdown report and replaces the
"## Graph" section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchlib import machine_line, replace_section  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from mlla_graph.config import Config, GraphConfig, VoConfig, load_config  # noqa: E402
from mlla_graph.estimators.graph import smooth  # noqa: E402
from mlla_graph.estimators.graph.builder import ForwardPass, prior_factors  # noqa: E402
from mlla_graph.estimators.graph.factors import imu_params, pose_cov_to_G  # noqa: E402
from mlla_graph.estimators.graph.keys import B, V, X  # noqa: E402
from mlla_graph.estimators.graph.online import online_pass, online_result  # noqa: E402
from mlla_graph.eval.metrics import compute_metrics, position_errors  # noqa: E402
from mlla_graph.sim.imu import simulate_imu  # noqa: E402
from mlla_graph.sim.scenario import simulate  # noqa: E402
from mlla_graph.sim.vo import keyframe_times, simulate_vo  # noqa: E402

MODES = ("off", "relative", "absolute")


def plain_imu_isam2(ds, keyframe_t: list[float]) -> tuple[float, np.ndarray]:
    """GTSAM's textbook loop: priors, raw samples into PreintegratedCombinedMeasurements,
    one CombinedImuFactor and one iSAM2 update per keyframe, the newest pose read back.
    Returns (runtime s, per-keyframe ms)."""
    t0 = time.perf_counter()
    c = ds.imu_calibration
    params = imu_params(ds.gravity_G, c.accel_noise_density, c.gyro_noise_density, c.accel_bias_random_walk,
                        c.gyro_bias_random_walk, 1e-3)
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    graph, values = prior_factors(ds, GraphConfig(use_vo=False))  # IMU only: no VO calibration variable
    isam.update(graph, values)
    t, a, w = ds.imu.t_s, ds.imu.accel_mps2, ds.imu.gyro_radps
    pose, vel, bias = values.atPose3(X(0)), values.atVector(V(0)), values.atConstantBias(B(0))
    idx = np.searchsorted(t, np.asarray(keyframe_t) - 1e-9)
    lat = []
    for k in range(1, len(keyframe_t)):
        c0 = time.perf_counter()
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        for i in range(idx[k - 1], idx[k]):
            pim.integrateMeasurement(a[i], w[i], t[i + 1] - t[i])
        pred = pim.predict(gtsam.NavState(pose, vel), bias)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        values.insert(X(k), pred.pose())
        values.insert(V(k), pred.velocity())
        values.insert(B(k), bias)
        isam.update(graph, values)
        pose = isam.calculateEstimatePose3(X(k))
        vel = isam.calculateEstimateVector(V(k))
        bias = isam.calculateEstimateConstantBias(B(k))
        lat.append(1e3 * (time.perf_counter() - c0))
    return time.perf_counter() - t0, np.asarray(lat)


def noise_free(sim, cfg: Config):
    ds, motion = sim.dataset, sim.motion
    imu, _ = simulate_imu(motion, cfg.imu, ds.gravity_G, np.random.default_rng(0), noise=False)
    vo_cfg = cfg.vo.model_copy(update={k: 0.0 for k in ("scale_error", "heading_error_deg") if k in VoConfig.model_fields})
    vo = simulate_vo(motion, keyframe_times(motion.t_start, motion.t_end, vo_cfg), vo_cfg, np.random.default_rng(0), noise=False)
    nav = ds.groundtruth_nav.copy()
    nav[:, 4:] = 0.0
    return replace(ds, imu=imu, vo=vo, initial=replace(ds.initial, state=motion.nav_state(motion.t_start)),
                   groundtruth_nav=nav, frames=None)


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def last_keyframe_agreement(fp: ForwardPass, batch_result) -> tuple[float, float]:
    """max |online - batch| over the axes at the last keyframe, and the smaller stated sigma there."""
    rec = fp.records[-1]
    _, P_on, _ = pose_cov_to_G(rec.pose.rotation().matrix(), rec.cov_xv[:6, :6])
    d = np.abs(rec.pose.translation() - batch_result.trajectory.p_BinG_m[-1])
    sig = np.minimum(np.sqrt(np.diag(P_on)), np.sqrt(np.diag(batch_result.cov_pos[-1])))
    return float(d.max()), float(sig[np.argmax(d)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = load_config(args.config)

    t0 = time.perf_counter()
    sim = simulate(cfg, args.seed)
    t_sim = time.perf_counter() - t0
    ds = sim.dataset
    duration = float(ds.imu.t_s[-1] - ds.imu.t_s[0])

    online, batch = {}, {}
    for mode in MODES:
        fp, solver = online_pass(ds, cfg, mode)
        online[mode] = (fp, online_result(fp), solver.fallbacks)
    for mode in MODES:
        batch[mode] = smooth(ds, cfg, mode)
    plain_s, plain_lat = plain_imu_isam2(ds, online["off"][0].keyframe_t)

    nf = noise_free(sim, cfg)
    nf_err = {}
    for name, res in (("online", online_result(online_pass(nf, cfg, "off")[0])), ("batch", smooth(nf, cfg, "off").result)):
        nf_err[name] = float(np.linalg.norm(position_errors(res, nf.groundtruth), axis=1).max())
    nf_imu = online_result(online_pass(replace(nf, vo=None), cfg, "off")[0])
    nf_imu_err = float(np.linalg.norm(position_errors(nf_imu, nf.groundtruth), axis=1).max())

    lines = [
        f"Machine: {machine_line()}. Paper scenario, seed {args.seed}: {duration:.0f} s traverse, "
        f"{len(online['off'][0].keyframe_t)} keyframes (1 s, the VO's), {len(ds.frames or [])} frames at "
        f"{cfg.camera.frame_rate_hz:g} Hz, {len(ds.imu)} IMU samples (simulated in {t_sim:.1f} s).",
        "",
        "### Accuracy",
        "",
        "| mode | estimator | RMSE pos [m] | max [m] | NEES pos (3 dof) | RMSE att [deg] | NEES att | final bias err gyro [deg/h] / accel [mg] | fixes (false) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mode in MODES:
        for name, res in (("online", online[mode][1]), ("batch", batch[mode].result)):
            m = compute_metrics(res, ds.groundtruth, ds.groundtruth_nav)
            n_false = sum(f.is_false for f in res.fixes)
            lines.append(
                f"| {mode} | {name} | {m.rmse_pos_m:.3f} | {m.max_pos_err_m:.3f} | {m.nees_pos_mean:.1f} | "
                f"{m.rmse_ori_deg:.3f} | {m.nees_ori_mean:.1f} | {m.final_bias_gyro_err_dph:.2f} / "
                f"{m.final_bias_accel_err_mg:.3f} | {len(res.fixes)} ({n_false}) |"
            )
    lines += [
        "",
        f"Noise-free data (exact IMU and VO, true start), max position error over the keyframes: online "
        f"{1e3 * nf_err['online']:.2f} mm, batch {1e3 * nf_err['batch']:.2f} mm (acceptance < 10 mm); IMU alone "
        f"(no VO) dead-reckoned by the graph: {1e3 * nf_imu_err:.1f} mm after {duration:.0f} s.",
        "",
        "Online vs batch at the last keyframe, max axis difference / smaller 1 sigma there: "
        + ", ".join(
            "{}: {:.3f} / {:.3f} m".format(mode, *last_keyframe_agreement(online[mode][0], batch[mode].result))
            for mode in MODES
        )
        + ".",
        "",
        "### Online (iSAM2, one update per keyframe)",
        "",
        "| mode | runtime [s] | real-time factor | RTF without matching | keyframe latency p50 / p99 / max [ms] | "
        "iSAM2 update p50 / p99 [ms] | matcher per frame p50 / p99 [ms], total [s] | fix factors | QR fallbacks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mode in MODES:
        fp, res, fb = online[mode]
        match_s = sum(fp.match_ms) / 1e3
        lat = np.asarray(fp.latency_ms)
        lines.append(
            f"| {mode} | {fp.runtime_s:.2f} | {duration / fp.runtime_s:.0f}x | {duration / (fp.runtime_s - match_s):.0f}x | "
            f"{pct(lat, 50):.1f} / {pct(lat, 99):.1f} / {lat.max():.1f} | {pct(fp.update_ms, 50):.1f} / "
            f"{pct(fp.update_ms, 99):.1f} | {pct(fp.match_ms, 50):.1f} / {pct(fp.match_ms, 99):.1f}, {match_s:.2f} | "
            f"{fp.n_fix_factors} | {fb} |"
        )
    lines.append(
        f"| plain GTSAM IMU-only iSAM2 loop (same keyframes) | {plain_s:.2f} | {duration / plain_s:.0f}x | - | "
        f"{pct(plain_lat, 50):.1f} / {pct(plain_lat, 99):.1f} / {plain_lat.max():.1f} | - | - | - | - |"
    )
    lines += [
        "",
        "Cost over the plain loop (runtime ratio): "
        + ", ".join(f"{mode} {online[mode][0].runtime_s / plain_s:.1f}x" for mode in MODES)
        + f"; MLLA (absolute) over the graph alone: {online['absolute'][0].runtime_s / online['off'][0].runtime_s:.1f}x, "
        f"of which the matcher {sum(online['absolute'][0].match_ms) / 1e3 / online['absolute'][0].runtime_s:.0%}.",
        "Keyframe latency: the keyframe's own cycle (IMU factor, VO, the pending fix batch, iSAM2 update, estimate "
        "and joint marginal of X, V); frames are matched as they arrive between keyframes (matcher column).",
        "",
        "### Batch (forward pass for data association, then Levenberg-Marquardt, then marginals)",
        "",
        "| mode | forward pass [s] | LM [s] (iterations) | marginals [s] | total [s] | graph error before / after |",
        "|---|---|---|---|---|---|",
    ]
    for mode in MODES:
        b = batch[mode]
        lines.append(
            f"| {mode} | {b.forward_s:.2f} | {b.solve_s:.2f} ({b.iterations}) | {b.marginals_s:.2f} | "
            f"{b.result.runtime_s:.2f} | {b.error_initial:.1f} / {b.error_final:.1f} |"
        )
    report = "\n".join(lines)
    print(report)
    replace_section("Graph", report)


if __name__ == "__main__":
    main()
