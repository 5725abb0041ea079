"""The on-disk run format (docs/dataset.md): one directory per run, read into and written
from a ``types.Dataset`` (defined there with its calibration types, so that the estimators
need none of this module's YAML, pydantic schema or catalog code; imported here too).

Only ``meta.yaml`` and ``imu.csv`` are mandatory, so recorded (real) runs with, say, GNSS
fixes replay through the same path as simulated ones. Writing goes to a temporary sibling
directory renamed into place at the end, so a directory that exists is complete.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import yaml
from pydantic import ValidationError

from mlla_graph import DataError, data_error
from mlla_graph.camera import PinholeCamera
from mlla_graph.config import Config, MapModelConfig, config_from_dict, config_to_dict
from mlla_graph.data.atomic import atomic_directory
from mlla_graph.data.catalog import read_catalog, write_craters, write_rocks
from mlla_graph.data.csvio import read_table, require_increasing, write_table
from mlla_graph.data.tum import read_tum, write_tum
from mlla_graph.geometry import matrix_to_quat, quat_to_matrix
from mlla_graph.stereo import StereoModel
from mlla_graph.types import (
    Calibration,
    Dataset,
    Detection,
    Frame,
    ImuCalibration,
    ImuSeries,
    InitialState,
    LandmarkClass,
    Landmarks,
    NavState,
    PositionFix,
    Stream,
    StrictModel,
    Vec3,
    Vec4,
    VoMeasurement,
)

FORMAT_VERSION = 1
IMU_COLUMNS = ["t", "ax", "ay", "az", "wx", "wy", "wz"]
NAV_COLUMNS = ["t", "vx", "vy", "vz", "bgx", "bgy", "bgz", "bax", "bay", "baz"]
FIX_COLUMNS = ["t", "x", "y", "z", "cxx", "cxy", "cxz", "cyy", "cyz", "czz"]
_UPPER6 = [(i, j) for i in range(6) for j in range(i, 6)]
VO_COLUMNS = ["t0", "t1", "x", "y", "z", "qx", "qy", "qz", "qw"] + [f"c{i}{j}" for i, j in _UPPER6]
STREAMS_DIR = "streams"  # streams/NAME.csv: the samples of the measurement source NAME
_STREAM_NAME = re.compile(r"[a-z][a-z0-9_]*")
_DETECTION_KEYS = {"class", "bbox", "confidence", "range_m", "size_m", "partial", "true_id"}


class InitialStateModel(StrictModel):
    t_s: float
    q_BtoG: Vec4
    p_BinG_m: Vec3
    v_BinG_mps: Vec3
    bias_gyro_radps: Vec3 = (0.0, 0.0, 0.0)
    bias_accel_mps2: Vec3 = (0.0, 0.0, 0.0)
    sigma_att_rad: Vec3
    sigma_pos_m: Vec3
    sigma_vel_mps: Vec3
    sigma_bias_gyro_radps: Vec3
    sigma_bias_accel_mps2: Vec3


class MetaModel(StrictModel):
    format_version: int
    seed: int | None = None
    gravity_mps2: Vec3
    calibration: Calibration
    initial_state: InitialStateModel | None = None  # None: estimators/alignment.py finds one from the data
    map_model: MapModelConfig | None = None  # the orbital map's stated error and look-alike densities
    config: dict | None = None


def calibration_from_config(cfg: Config) -> tuple[PinholeCamera, StereoModel, ImuCalibration]:
    imu = cfg.imu
    return (
        PinholeCamera.from_config(cfg.camera),
        StereoModel.from_config(cfg),
        ImuCalibration(
            rate_hz=imu.rate_hz,
            accel_noise_density=imu.accel_noise_density,
            gyro_noise_density=imu.gyro_noise_density,
            accel_bias_random_walk=imu.accel_bias_random_walk,
            gyro_bias_random_walk=imu.gyro_bias_random_walk,
        ),
    )


# ---------------------------------------------------------------- writing


def _vec(a) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


def _meta_dict(ds: Dataset) -> dict:
    """meta.yaml's content; the camera, stereo and initial_state sections only when present."""
    cam, st, s0 = ds.camera, ds.stereo, ds.initial
    calibration: dict = {}
    if cam is not None:
        calibration["camera"] = {
            "width_px": cam.width_px,
            "height_px": cam.height_px,
            "focal_px": float(cam.focal_px),
            "cx_px": float(cam.cx_px),
            "cy_px": float(cam.cy_px),
            "q_CtoB": _vec(matrix_to_quat(cam.R_CtoB)),
            "p_CinB_m": _vec(cam.p_CinB_m),
        }
    if st is not None:
        calibration["stereo"] = {
            "baseline_m": st.baseline_m,
            "disparity_sigma_px": st.disparity_sigma_px,
            "min_range_m": st.min_range_m,
            "max_range_m": st.max_range_m,
            "bearing_cone_deg": float(np.degrees(st.bearing_cone_rad)),
        }
    calibration["imu"] = ds.imu_calibration.model_dump()
    meta = {
        "format_version": FORMAT_VERSION,
        "seed": ds.seed,
        "gravity_mps2": _vec(ds.gravity_G),
        "calibration": calibration,
    }
    if s0 is not None:
        x0 = s0.state
        meta["initial_state"] = {
            "t_s": float(x0.t_s),
            "q_BtoG": _vec(x0.q_BtoG),
            "p_BinG_m": _vec(x0.p_BinG_m),
            "v_BinG_mps": _vec(x0.v_BinG_mps),
            "bias_gyro_radps": _vec(x0.bias_gyro_radps),
            "bias_accel_mps2": _vec(x0.bias_accel_mps2),
            "sigma_att_rad": _vec(s0.sigma_att_rad),
            "sigma_pos_m": _vec(s0.sigma_pos_m),
            "sigma_vel_mps": _vec(s0.sigma_vel_mps),
            "sigma_bias_gyro_radps": _vec(s0.sigma_bias_gyro_radps),
            "sigma_bias_accel_mps2": _vec(s0.sigma_bias_accel_mps2),
        }
    if ds.map_model is not None:
        meta["map_model"] = ds.map_model.model_dump(mode="json")
    meta["config"] = config_to_dict(ds.config)
    return meta


def _frame_line(f: Frame) -> str:
    dets = [
        {
            "class": d.cls.label,
            "bbox": [round(float(x), 3) for x in d.bbox_px],
            "confidence": round(float(d.confidence), 4),
            "range_m": round(float(d.range_m), 4),
            "size_m": round(float(d.size_m), 4),
            "partial": bool(d.partial),
            "true_id": int(d.true_id),
        }
        for d in f.detections
    ]
    return json.dumps({"t": round(float(f.t_s), 6), "detections": dets}, separators=(",", ":"))


def write_dataset(ds: Dataset, out: str | Path, force: bool = False, extra: dict[str, str] | None = None) -> Path:
    """Write ``ds`` to directory ``out``. The files go to a temporary sibling first and
    the directory appears only when complete. An existing ``out`` needs ``force``.
    ``extra`` maps file names to text written beside the run's own files (an importer's
    ``origin.yaml``; ``load_dataset`` does not read them)."""
    out = Path(out)
    with atomic_directory(out, force) as tmp:
        for name, text in (extra or {}).items():
            (tmp / name).write_text(text)
        imu = ds.imu
        write_table(
            tmp / "imu.csv", IMU_COLUMNS, np.column_stack([imu.t_s, imu.accel_mps2, imu.gyro_radps]),
            ["%.9f"] + ["%.12g"] * 6,  # ns: a recorded IMU's times (and a logger's filled stretches) survive
        )
        if ds.groundtruth is not None:
            write_tum(tmp / "groundtruth.tum", ds.groundtruth)
        if ds.groundtruth_nav is not None:
            write_table(tmp / "groundtruth_nav.csv", NAV_COLUMNS, ds.groundtruth_nav, ["%.6f"] + ["%.12g"] * 9)
        if ds.frames is not None:
            with open(tmp / "frames.jsonl", "w") as fh:
                fh.writelines(_frame_line(f) + "\n" for f in ds.frames)
        if ds.vo is not None:
            rows = [
                [m.t0_s, m.t1_s, *m.p_B1inB0_m, *m.q_B1toB0, *(m.cov[i, j] for i, j in _UPPER6)] for m in ds.vo
            ]
            write_table(tmp / "vo.csv", VO_COLUMNS, np.array(rows), ["%.6f"] * 2 + ["%.12g"] * (len(VO_COLUMNS) - 2))
        if ds.fixes is not None:
            rows = [[f.t_s, *f.p_BinG_m, *(f.cov_m2[i, j] for i in range(3) for j in range(i, 3))] for f in ds.fixes]
            write_table(tmp / "fixes.csv", FIX_COLUMNS, np.array(rows), ["%.6f"] + ["%.12g"] * 9)
        for name, stream in (ds.streams or {}).items():
            (tmp / STREAMS_DIR).mkdir(exist_ok=True)
            formats = ["%.9f"] + ["%.12g"] * (len(stream.columns) - 1)
            write_table(tmp / STREAMS_DIR / f"{name}.csv", list(stream.columns), stream.values, formats)
        for prefix, lm in (("map", ds.map_landmarks), ("true", ds.true_landmarks)):
            if lm is not None:
                write_craters(tmp / f"{prefix}_craters.csv", lm)
                write_rocks(tmp / f"{prefix}_rocks.csv", lm)
        # meta.yaml last: its presence marks the file set as written.
        (tmp / "meta.yaml").write_text(yaml.safe_dump(_meta_dict(ds), sort_keys=False, default_flow_style=None))
    return out


# ---------------------------------------------------------------- reading


def _read_meta(path: Path) -> MetaModel:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise data_error(path, f"invalid YAML: {getattr(err, 'problem', err)}", line=mark.line + 1 if mark else None) from None
    if not isinstance(data, dict):
        raise data_error(path, "expected a mapping at the top level")
    try:
        meta = MetaModel.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        key = ".".join(str(p) for p in first["loc"])
        msg = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
        raise data_error(path, msg, field=key) from None
    if meta.format_version != FORMAT_VERSION:
        raise data_error(path, f"format_version {meta.format_version} is not supported (expected {FORMAT_VERSION})", field="format_version")
    for key, value in meta.model_dump().items():
        if key != "config":
            _require_finite(path, key, value)
    return meta


def _require_finite(path: Path, key: str, value) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _require_finite(path, f"{key}.{k}", v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            _require_finite(path, key, v)
    elif isinstance(value, float) and not math.isfinite(value):
        raise data_error(path, f"value {value} is not finite", field=key)


def _read_imu(path: Path) -> ImuSeries:
    t = read_table(path, IMU_COLUMNS)
    if len(t["t"]) < 2:
        raise data_error(path, "needs at least 2 samples")
    require_increasing(path, t["t"])
    return ImuSeries(
        t_s=t["t"],
        accel_mps2=np.column_stack([t["ax"], t["ay"], t["az"]]),
        gyro_radps=np.column_stack([t["wx"], t["wy"], t["wz"]]),
    )


def _parse_detection(path: Path, lineno: int, k: int, d) -> Detection:
    where = f"detections[{k}]"
    if not isinstance(d, dict):
        raise data_error(path, "expected an object", line=lineno, field=where)
    missing = _DETECTION_KEYS - {"true_id"} - set(d)
    if missing:
        raise data_error(path, f"missing key(s) {', '.join(sorted(missing))}", line=lineno, field=where)
    unknown = set(d) - _DETECTION_KEYS
    if unknown:
        raise data_error(path, f"unknown key(s) {', '.join(sorted(unknown))}", line=lineno, field=where)
    try:
        cls = LandmarkClass.from_label(str(d["class"]))
    except ValueError as err:
        raise data_error(path, str(err), line=lineno, field=f"{where}.class") from None
    bbox = d["bbox"]
    if not (isinstance(bbox, list) and len(bbox) == 4 and all(_is_number(x) for x in bbox)):
        raise data_error(path, "expected 4 finite numbers [u_min, v_min, u_max, v_max]", line=lineno, field=f"{where}.bbox")
    if bbox[2] < bbox[0] or bbox[3] < bbox[1]:
        raise data_error(path, "u_max < u_min or v_max < v_min", line=lineno, field=f"{where}.bbox")
    for key in ("confidence", "range_m", "size_m"):
        if not _is_number(d[key]):
            raise data_error(path, f"'{d[key]}' is not a finite number", line=lineno, field=f"{where}.{key}")
    if d["range_m"] <= 0 or d["size_m"] <= 0:
        raise data_error(path, "range_m and size_m must be positive", line=lineno, field=where)
    if not isinstance(d["partial"], bool):
        raise data_error(path, "expected true or false", line=lineno, field=f"{where}.partial")
    true_id = d.get("true_id", -1)
    if not isinstance(true_id, int) or isinstance(true_id, bool):
        raise data_error(path, "expected an integer", line=lineno, field=f"{where}.true_id")
    u_min, v_min, u_max, v_max = (float(x) for x in bbox)
    return Detection(
        cls=cls,
        bbox_px=(u_min, v_min, u_max, v_max),
        confidence=float(d["confidence"]),
        range_m=float(d["range_m"]),
        size_m=float(d["size_m"]),
        partial=d["partial"],
        true_id=true_id,
    )


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _read_frames(path: Path) -> list[Frame]:
    frames: list[Frame] = []
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise data_error(path, f"cannot read: {err.strerror}") from None
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as err:
            raise data_error(path, f"invalid JSON: {err.msg}", line=lineno) from None
        if not isinstance(obj, dict) or set(obj) != {"t", "detections"}:
            raise data_error(path, "expected an object with keys 't' and 'detections'", line=lineno)
        if not _is_number(obj["t"]):
            raise data_error(path, f"'{obj['t']}' is not a finite number", line=lineno, field="t")
        if frames and obj["t"] <= frames[-1].t_s:
            raise data_error(path, "time goes backwards or repeats", line=lineno, field="t")
        if not isinstance(obj["detections"], list):
            raise data_error(path, "expected a list", line=lineno, field="detections")
        dets = tuple(_parse_detection(path, lineno, k, d) for k, d in enumerate(obj["detections"]))
        frames.append(Frame(t_s=float(obj["t"]), detections=dets))
    return frames


def _read_vo(path: Path) -> list[VoMeasurement]:
    t = read_table(path, VO_COLUMNS)
    require_increasing(path, t["t0"], field="t0")
    bad = np.nonzero(t["t1"] <= t["t0"])[0]
    if len(bad):
        raise data_error(path, "t1 must be after t0", line=int(bad[0]) + 2, field="t1")
    out = []
    for k in range(len(t["t0"])):
        cov = np.zeros((6, 6))
        for i, j in _UPPER6:
            cov[i, j] = cov[j, i] = t[f"c{i}{j}"][k]
        q = np.array([t[c][k] for c in ("qx", "qy", "qz", "qw")])
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise data_error(path, "quaternion is not unit", line=k + 2, field="qw")
        _require_spd(path, cov, k + 2)
        out.append(
            VoMeasurement(
                t0_s=float(t["t0"][k]), t1_s=float(t["t1"][k]), q_B1toB0=q / np.linalg.norm(q),
                p_B1inB0_m=np.array([t["x"][k], t["y"][k], t["z"][k]]), cov=cov,
            )
        )
    return out


def _require_spd(path: Path, cov: np.ndarray, lineno: int) -> None:
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise data_error(path, "covariance is not positive definite", line=lineno)


def _read_fixes(path: Path) -> list[PositionFix]:
    t = read_table(path, FIX_COLUMNS)
    require_increasing(path, t["t"], strict=False)
    out = []
    for k in range(len(t["t"])):
        c = [t[n][k] for n in ("cxx", "cxy", "cxz", "cyy", "cyz", "czz")]
        cov = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
        _require_spd(path, cov, k + 2)
        out.append(PositionFix(t_s=float(t["t"][k]), p_BinG_m=np.array([t["x"][k], t["y"][k], t["z"][k]]), cov_m2=cov))
    return out


def _read_stream(path: Path) -> Stream:
    """A measurement source's samples: a header whose first column is ``t``, then any
    columns of numbers (the source checks which), time strictly increasing."""
    if not _STREAM_NAME.fullmatch(path.stem):
        raise data_error(path, "a stream's name (the file's) must be lower case letters, digits and '_'")
    try:
        with open(path, newline="") as fh:
            header = [h.strip() for h in fh.readline().rstrip("\r\n").split(",")]
    except (OSError, UnicodeDecodeError):
        header = ["t"]  # read_table names what is wrong
    if header[0] != "t":
        raise data_error(path, f"the first column must be 't', found '{header[0]}'", line=1)
    table = read_table(path, ["t"], optional=tuple(header[1:]))
    require_increasing(path, table["t"])
    return Stream(tuple(header), np.column_stack([table[c] for c in header]))


def _streams(run: Path) -> dict[str, Stream] | None:
    folder = run / STREAMS_DIR
    if not folder.is_dir():
        return None
    return {p.stem: _read_stream(p) for p in sorted(folder.glob("*.csv"))}


def _optional(path: Path, reader):
    return reader(path) if path.exists() else None


def _catalog(run: Path, prefix: str) -> Landmarks | None:
    craters, rocks = run / f"{prefix}_craters.csv", run / f"{prefix}_rocks.csv"
    if not craters.exists() and not rocks.exists():
        return None
    return read_catalog(craters if craters.exists() else None, rocks if rocks.exists() else None)


def _camera_and_stereo(
    meta_path: Path, cal: Calibration, has_frames: bool
) -> tuple[PinholeCamera | None, StereoModel | None]:
    """The camera and stereo models of meta.yaml's calibration; frames need both, and the
    stereo model needs the camera (its focal length)."""
    cc, sc = cal.camera, cal.stereo
    if has_frames:
        for key, section in (("calibration.camera", cc), ("calibration.stereo", sc)):
            if section is None:
                raise data_error(meta_path, "missing: the run has frames.jsonl, whose detections need it", field=key)
    if sc is not None and cc is None:
        raise data_error(meta_path, "needs calibration.camera (its focal length)", field="calibration.stereo")
    if cc is None:
        return None, None
    camera = PinholeCamera(
        width_px=cc.width_px, height_px=cc.height_px, focal_px=cc.focal_px, cx_px=cc.cx_px, cy_px=cc.cy_px,
        R_CtoB=quat_to_matrix(np.array(cc.q_CtoB)), p_CinB_m=np.array(cc.p_CinB_m),
    )
    if sc is None:
        return camera, None
    stereo = StereoModel(
        baseline_m=sc.baseline_m, focal_px=cc.focal_px, disparity_sigma_px=sc.disparity_sigma_px,
        min_range_m=sc.min_range_m, max_range_m=sc.max_range_m, bearing_cone_rad=math.radians(sc.bearing_cone_deg),
    )
    return camera, stereo


def _initial_state(s: InitialStateModel) -> InitialState:
    return InitialState(
        state=NavState(
            t_s=s.t_s, q_BtoG=np.array(s.q_BtoG) / np.linalg.norm(s.q_BtoG), p_BinG_m=np.array(s.p_BinG_m),
            v_BinG_mps=np.array(s.v_BinG_mps), bias_gyro_radps=np.array(s.bias_gyro_radps),
            bias_accel_mps2=np.array(s.bias_accel_mps2),
        ),
        sigma_att_rad=np.array(s.sigma_att_rad), sigma_pos_m=np.array(s.sigma_pos_m),
        sigma_vel_mps=np.array(s.sigma_vel_mps), sigma_bias_gyro_radps=np.array(s.sigma_bias_gyro_radps),
        sigma_bias_accel_mps2=np.array(s.sigma_bias_accel_mps2),
    )


def load_dataset(path: str | Path) -> Dataset:
    """Read and validate a run directory. Raises DataError naming file, line and field."""
    run = Path(path)
    if not run.is_dir():
        raise DataError(f"{run}: not a run directory")
    for name in ("meta.yaml", "imu.csv"):
        if not (run / name).exists():
            raise DataError(f"{run / name}: missing (a run needs meta.yaml and imu.csv)")
    meta = _read_meta(run / "meta.yaml")
    cfg = config_from_dict(meta.config, f"{run / 'meta.yaml'}: config") if meta.config is not None else Config()
    cal = meta.calibration
    camera, stereo = _camera_and_stereo(run / "meta.yaml", cal, (run / "frames.jsonl").exists())
    nav = _optional(run / "groundtruth_nav.csv", lambda p: read_table(p, NAV_COLUMNS))
    if nav is not None:
        require_increasing(run / "groundtruth_nav.csv", nav["t"])
        nav = np.column_stack([nav[c] for c in NAV_COLUMNS])
    return Dataset(
        seed=meta.seed,
        config=cfg,
        gravity_G=np.array(meta.gravity_mps2),
        camera=camera,
        stereo=stereo,
        imu_calibration=cal.imu,
        initial=None if meta.initial_state is None else _initial_state(meta.initial_state),
        imu=_read_imu(run / "imu.csv"),
        groundtruth=_optional(run / "groundtruth.tum", read_tum),
        groundtruth_nav=nav,
        frames=_optional(run / "frames.jsonl", _read_frames),
        vo=_optional(run / "vo.csv", _read_vo),
        fixes=_optional(run / "fixes.csv", _read_fixes),
        streams=_streams(run),
        map_landmarks=_catalog(run, "map"),
        true_landmarks=_catalog(run, "true"),
        map_model=meta.map_model,
        path=run,
    )
