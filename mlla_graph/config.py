"""Configuration: one pydantic model per component, unknown keys are errors.

Every field's unit is in its name or its description; angles are in degrees here (the
config boundary) and converted once by the ``*_rad`` properties. The defaults are the
paper's scenario; ``configs/paper.yaml`` spells them out with their sources. The sections
live in ``mlla_graph.sections`` (``world``, ``sim``, ``estimators``); this module assembles
them into ``Config``, loads, validates and dumps it, and re-exports the sections, so
``from mlla_graph.config import X`` is the way to import them (a state source's own block,
``sections.estimators.WheelSourceConfig`` and its kin, is reached as ``Config().sources.NAME``
and typed as its base ``StateSourceConfig``).
"""

from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from mlla_graph import ConfigError
from mlla_graph.sections import Section, Vec2, Vec3
from mlla_graph.sections.estimators import (
    EkfConfig,
    ExternalSourceConfig,
    FixSourceConfig,
    GraphConfig,
    ImuSourceConfig,
    JudgedSourceConfig,
    MapModelConfig,
    MllaConfig,
    MllaSourceConfig,
    PoseSourceConfig,
    ReacquireConfig,
    SourcesConfig,
    StateSourceConfig,
)
from mlla_graph.sections.sim import (
    CameraConfig,
    DetectorConfig,
    GnssConfig,
    ImuConfig,
    InitialConfig,
    RenderConfig,
    StereoConfig,
    TrajectoryConfig,
    VehicleConfig,
    VoConfig,
    WheelConfig,
)
from mlla_graph.sections.world import (
    CraterConfig,
    OrbitalMapConfig,
    RockConfig,
    SceneConfig,
)

__all__ = [
    "Config",
    "ConfigError",
    "Section",
    "Vec2",
    "Vec3",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "load_config",
    "SceneConfig",
    "CraterConfig",
    "RockConfig",
    "OrbitalMapConfig",
    "VehicleConfig",
    "TrajectoryConfig",
    "ImuConfig",
    "CameraConfig",
    "StereoConfig",
    "RenderConfig",
    "DetectorConfig",
    "VoConfig",
    "GnssConfig",
    "WheelConfig",
    "InitialConfig",
    "MapModelConfig",
    "MllaConfig",
    "ImuSourceConfig",
    "JudgedSourceConfig",
    "ReacquireConfig",
    "StateSourceConfig",
    "FixSourceConfig",
    "MllaSourceConfig",
    "ExternalSourceConfig",
    "PoseSourceConfig",
    "SourcesConfig",
    "EkfConfig",
    "GraphConfig",
]


class Config(Section):
    gravity_mps2: Vec3 = Field((0.0, 0.0, -1.62), description="gravity in G [m/s^2] (lunar)")
    scene: SceneConfig = SceneConfig()
    craters: CraterConfig = CraterConfig()
    rocks: RockConfig = RockConfig()
    orbital_map: OrbitalMapConfig = OrbitalMapConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    imu: ImuConfig = ImuConfig()
    camera: CameraConfig = CameraConfig()
    stereo: StereoConfig = StereoConfig()
    detector: DetectorConfig = DetectorConfig()
    render: RenderConfig = RenderConfig()
    vo: VoConfig = VoConfig()
    initial: InitialConfig = InitialConfig()
    mlla: MllaConfig = MllaConfig()
    sources: SourcesConfig = SourcesConfig()
    ekf: EkfConfig = EkfConfig()
    graph: GraphConfig = GraphConfig()
    gnss: GnssConfig = GnssConfig()
    wheel: WheelConfig = WheelConfig()

    @model_validator(mode="after")
    def _scene(self) -> "Config":
        if self.trajectory.source == "spline" and not self.camera.enabled:
            raise ValueError("trajectory.source 'spline' follows the lunar terrain, which camera.enabled false does not build")
        if self.trajectory.source == "vehicle" and self.camera.enabled:
            raise ValueError("trajectory.source 'vehicle' has no lunar scene under its road: set camera.enabled false")
        return self


def _format_validation_error(source: str, err: ValidationError) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"]) or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{source}: key '{key}': {msg}{extra}"


def config_from_dict(data: dict, source: str = "<config>") -> Config:
    """Validate a nested dict into a Config; errors name the source and the key path."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(source, err)) from None


def load_config(path: str | Path | None = None) -> Config:
    """Load a YAML config file; ``None`` gives the paper defaults."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read config: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise ConfigError(f"{where}: invalid YAML: {getattr(err, 'problem', err)}") from None
    return config_from_dict(data, str(path))


def config_to_dict(cfg: Config) -> dict:
    """Plain nested dict (lists, not tuples), the form written to meta.yaml and shown."""
    return cfg.model_dump(mode="json")


def _yaml_scalar(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix("\n...").strip()


def dump_config(cfg: Config, comments: bool = True) -> str:
    """YAML of the full config; with ``comments`` every key carries its description
    (unit and source) as a trailing comment, the form of ``configs/paper.yaml``."""
    if not comments:
        return yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=None)
    lines: list[str] = [
        "# mlla_graph configuration. Units are in the key names or the comments; angles in degrees.",
        "# Sources: 'paper ...' values come from the paper; 'chosen' ones replace tables lost in",
        "# the paper's text, with the reason. Regenerate with: mlla config show > configs/paper.yaml",
    ]

    def emit(model: BaseModel, indent: str) -> None:
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                # The docstring's first paragraph, on one line.
                doc = " ".join((type(value).__doc__ or "").strip().split("\n\n")[0].split())
                lines.append(f"{indent}{name}:" + (f"  # {doc}" if doc else ""))
                emit(value, indent + "  ")
                continue
            text = _yaml_scalar(_jsonable(value))
            desc = f"  # {info.description}" if info.description else ""
            lines.append(f"{indent}{name}: {text}{desc}")

    emit(cfg, "")
    return "\n".join(lines) + "\n"


def _jsonable(value):
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    return value
