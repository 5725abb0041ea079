"""The estimators' initial state from the data, for a run whose meta.yaml has none.

``ensure_initial(ds)`` returns the run unchanged when it has an initial state, else with one
found from its first absolute fixes and IMU samples (``align``), and one line saying what
was chosen and from what (the CLI prints it). The rules:

* start time t0: the first fix at or after the first IMU sample whose alignment window
  holds no IMU gap (``sources.imu_gaps``: missing or logger-filled samples; later gaps are
  the estimators' to bridge);
* position: that fix, with its own sigmas;
* velocity at t0 and the mean acceleration over the window: a weighted quadratic fit
  ``p(tau) = p0 + v tau + a tau^2 / 2`` per axis of the fixes within ``window_s`` of t0, or
  of the first 3 when fewer are (the fixes' axis variances; their correlations ignored).
  Its sigma: the fit's plus ``s_f * T / 2``, the velocity that the acceleration's variation
  over the window (T long), which the fit takes as constant, could build up in half of it;
  s_f is the standard deviation of the specific force over the window as the IMU saw it,
  of its horizontal part for the horizontal axes and of its vertical part for the vertical;
* heading: the direction of the horizontal velocity (body x forward, no sideslip), its
  sigma the velocity's across the track over the speed plus ``sideslip_rad``; below
  ``min_speed_mps``, or below 3 sigmas of the velocity across the track, the heading is
  not observable from the fixes and an initial_state is needed (MllaError);
* roll and pitch: those that turn the mean specific force over the window, each sample
  carried into the body frame at t0 by the gyro, into the direction of ``a - g`` (the fit's
  mean acceleration less gravity) in the heading frame; the sigma about each level axis is
  ``sqrt(sigma_ba^2 + sigma_a^2 + s_f^2) / |g|`` (the accelerometer bias, the fit's
  horizontal acceleration sigma on its worse axis, and the acceleration changes the
  constant fit misses);
* biases: zero, with sigmas ``accel_bias_sigma_mps2`` and ``gyro_bias_sigma_radps``, config
  free defaults wide enough for automotive MEMS IMUs (0.1 m/s^2 ~ 10 mg, 1e-3 rad/s ~ 200
  deg/h); a better IMU only converges its biases from a looser start.

Without fixes there is nothing to align to: MllaError asking for an initial_state
(alignment from visual odometry is not implemented).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from mlla_graph import MllaError
from mlla_graph.config import ImuSourceConfig
from mlla_graph.estimators.sources import imu_gaps
from mlla_graph.types import Dataset, InitialState, NavState, PositionFix


@dataclass(frozen=True)
class AlignmentOptions:
    window_s: float = 3.0  # fixes (and IMU) used after t0, stretched to the third fix [s]
    min_speed_mps: float = 0.5  # below it the heading is not taken from the velocity [m/s]
    sideslip_rad: float = math.radians(3.0)  # heading allowance for sideslip and IMU misalignment [rad]
    accel_bias_sigma_mps2: float = 0.1  # initial accelerometer bias sigma [m/s^2]
    gyro_bias_sigma_radps: float = 1e-3  # initial gyro bias sigma [rad/s]


def ensure_initial(
    ds: Dataset, imu: ImuSourceConfig = ImuSourceConfig(), options: AlignmentOptions = AlignmentOptions()
) -> tuple[Dataset, str | None]:
    """``ds`` with its initial state, and a description of the one chosen (None when the
    run had one: then ``ds`` is returned as it is); ``imu`` says what an IMU gap is."""
    if ds.initial is not None:
        return ds, None
    initial, text = align(ds, imu, options)
    return replace(ds, initial=initial), text


def require_initial(ds: Dataset) -> InitialState:
    """The run's initial state, which an estimator needs: ``ensure_initial`` gives the run one
    first; a run still without one is refused (MllaError)."""
    if ds.initial is None:
        where = ds.path / "meta.yaml" if ds.path is not None else "run"
        raise MllaError(f"{where}: no initial_state (estimators.alignment.ensure_initial finds one from the data first)")
    return ds.initial


def _need_initial(ds: Dataset, why: str) -> MllaError:
    where = ds.path / "meta.yaml" if ds.path is not None else "run"
    return MllaError(f"{where}: no initial_state, and {why}: give one in meta.yaml")


def _start_fix(ds: Dataset, fixes: list[PositionFix], imu: ImuSourceConfig, opts: AlignmentOptions) -> int:
    """Index of the first of the run's ``fixes`` at or after the first IMU sample whose
    alignment window holds no IMU gap (later gaps are the estimators' to bridge)."""
    t = ds.imu.t_s
    gaps = imu_gaps(ds.imu, imu)
    for k, fix in enumerate(fixes):
        if not t[0] - 1e-9 <= fix.t_s < t[-1]:
            continue
        if not any(a < fix.t_s + opts.window_s and b > fix.t_s for a, b in gaps):
            return k
    raise _need_initial(ds, f"no fix inside the IMU's span with {opts.window_s} s of measured IMU after it (sources.imu gaps)")


def _quadratic_fit(fixes: list[PositionFix], t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(v, a, var_v, var_a) per axis of the weighted fit p0 + v tau + a tau^2 / 2."""
    tau = np.array([f.t_s - t0 for f in fixes])
    X = np.column_stack([np.ones_like(tau), tau, 0.5 * tau**2])
    p = np.array([f.p_BinG_m for f in fixes])
    var = np.array([np.diag(f.cov_m2) for f in fixes])
    v, a, var_v, var_a = (np.zeros(3) for _ in range(4))
    for i in range(3):
        w = 1.0 / var[:, i]
        C = np.linalg.inv(X.T @ (w[:, None] * X))
        beta = C @ X.T @ (w * p[:, i])
        v[i], a[i], var_v[i], var_a[i] = beta[1], beta[2], C[1, 1], C[2, 2]
    return v, a, var_v, var_a


def _specific_force(ds: Dataset, t0: float, t1: float) -> tuple[np.ndarray, float, float]:
    """Time-weighted mean specific force over [t0, t1] in the body frame at t0 (each sample,
    held until the next, carried there by the integrated gyro), and the standard deviations
    of its horizontal-ish (x, y of that frame, RMS of the two) and vertical-ish (z) parts."""
    t, f, w = ds.imu.t_s, ds.imu.accel_mps2, ds.imu.gyro_radps
    i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, t1, side="left"))
    edges = np.clip(np.append(t[i0:i1], t1), t0, t1)
    dt = np.diff(edges)
    R = [Rotation.identity()]
    for rotvec in w[i0 : i1 - 1] * dt[:-1, None]:
        R.append(R[-1] * Rotation.from_rotvec(rotvec))
    f0 = Rotation.concatenate(R).apply(f[i0:i1])
    mean = (dt[:, None] * f0).sum(axis=0) / dt.sum()
    var = (dt[:, None] * (f0 - mean) ** 2).sum(axis=0) / dt.sum()
    return mean, math.sqrt(0.5 * (var[0] + var[1])), math.sqrt(var[2])


def _roll_pitch(f_B: np.ndarray, y_H: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (R = Ry(pitch) Rx(roll)) that turn the direction of ``f_B`` into that of
    ``y_H``, the upright solution."""
    f, y = f_B / np.linalg.norm(f_B), y_H / np.linalg.norm(y_H)
    r = math.hypot(f[1], f[2])
    roll = math.acos(float(np.clip(y[1] / r, -1.0, 1.0))) - math.atan2(f[2], f[1])
    roll = math.remainder(roll, 2.0 * math.pi)
    u = Rotation.from_euler("x", roll).apply(f)
    return roll, math.remainder(math.atan2(y[0], y[2]) - math.atan2(u[0], u[2]), 2.0 * math.pi)


def align(
    ds: Dataset, imu: ImuSourceConfig = ImuSourceConfig(), options: AlignmentOptions = AlignmentOptions()
) -> tuple[InitialState, str]:
    """The initial state from the run's first fixes and IMU samples (module doc) and its description."""
    opts = options
    if not ds.fixes:
        raise _need_initial(ds, "no fixes to find one from (alignment from visual odometry is not implemented)")
    k0 = _start_fix(ds, ds.fixes, imu, opts)
    first = ds.fixes[k0]
    t0 = first.t_s
    usable = [f for f in ds.fixes[k0:] if f.t_s <= ds.imu.t_s[-1]]
    times = sorted({f.t_s for f in usable})
    if len(times) < 3:
        raise _need_initial(ds, f"fewer than 3 fixes from the first usable one at t = {t0:.3f} s to the IMU's end")
    t1 = max(t0 + opts.window_s, times[2])
    window = [f for f in usable if f.t_s <= t1 + 1e-9]
    t1 = window[-1].t_s
    v, a, var_v, var_a = _quadratic_fit(window, t0)
    f_mean, s_f, s_up = _specific_force(ds, t0, t1)
    var_v = var_v + (0.5 * (t1 - t0) * np.array([s_f, s_f, s_up])) ** 2

    speed = math.hypot(v[0], v[1])
    yaw = math.atan2(v[1], v[0])
    sigma_across = math.sqrt(math.sin(yaw) ** 2 * var_v[0] + math.cos(yaw) ** 2 * var_v[1])
    if speed < opts.min_speed_mps or speed < 3.0 * sigma_across:
        raise _need_initial(
            ds, f"the horizontal speed at t = {t0:.3f} s, {speed:.2f} m/s (sigma {sigma_across:.2f} m/s across the track), "
            f"is too low for a heading from the fixes (needs {opts.min_speed_mps} m/s and 3 sigmas)"
        )
    sigma_yaw = math.hypot(sigma_across / speed, opts.sideslip_rad)

    gravity = np.asarray(ds.gravity_G, dtype=float)
    g = float(np.linalg.norm(gravity))
    y_H = Rotation.from_euler("z", -yaw).apply(a - gravity)
    roll, pitch = _roll_pitch(f_mean, y_H)
    sigma_tilt = math.sqrt(opts.accel_bias_sigma_mps2**2 + max(var_a[0], var_a[1]) + s_f**2) / g

    R0 = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    state = NavState(
        t_s=t0, q_BtoG=R0.as_quat(canonical=True), p_BinG_m=np.asarray(first.p_BinG_m, dtype=float).copy(),
        v_BinG_mps=v, bias_gyro_radps=np.zeros(3), bias_accel_mps2=np.zeros(3),
    )
    sigma_pos = np.sqrt(np.diag(first.cov_m2))
    initial = InitialState(
        state=state,
        sigma_att_rad=np.array([sigma_tilt, sigma_tilt, sigma_yaw]),
        sigma_pos_m=sigma_pos,
        sigma_vel_mps=np.sqrt(var_v),
        sigma_bias_gyro_radps=np.full(3, opts.gyro_bias_sigma_radps),
        sigma_bias_accel_mps2=np.full(3, opts.accel_bias_sigma_mps2),
    )
    deg = math.degrees
    text = (
        f"initial state from the data (the run has none): t0 = {t0:.3f} s (the first fix with no IMU gap "
        f"in its window); position = that fix (sigma {sigma_pos.max():.2f} m); velocity {speed:.2f} m/s (sigma "
        f"{np.sqrt(var_v).max():.2f} m/s) and yaw {deg(yaw):.1f} deg from east (sigma {deg(sigma_yaw):.1f} deg) from a "
        f"quadratic fit of {len(window)} fixes over {t1 - t0:.1f} s; roll {deg(roll):.1f} deg, pitch {deg(pitch):.1f} deg "
        f"(sigma {deg(sigma_tilt):.2f} deg) from the mean specific force over the same span less the fitted acceleration; "
        f"biases 0 (sigma {opts.accel_bias_sigma_mps2:g} m/s^2, {opts.gyro_bias_sigma_radps:g} rad/s)"
    )
    return initial, text
