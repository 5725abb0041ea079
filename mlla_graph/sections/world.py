"""Config sections of the simulated world: the scene, its craters and rocks, the orbital map
made of them (the simulator's truth; the estimators read ``estimators.MapModelConfig``)."""

from __future__ import annotations

from pydantic import Field, model_validator

from mlla_graph.sections import Section, Vec2, Vec3


class SceneConfig(Section):
    """The synthetic 250 m x 250 m lunar scene (paper §3.1)."""
    size_m: Vec2 = Field((250.0, 250.0), description="scene extent east x north, centred on the origin [m]")
    dem_spacing_m: float = Field(0.5, gt=0, description="DEM grid spacing [m]")
    relief_rms_m: float = Field(1.2, ge=0, description="RMS height of the gentle relief [m]")
    relief_corr_length_m: float = Field(40.0, gt=0, description="correlation length of the relief [m]")
    roughness_rms_m: float = Field(0.03, ge=0, description="RMS height of small-scale roughness [m]")
    roughness_corr_length_m: float = Field(2.0, gt=0, description="correlation length of roughness [m]")


class CraterConfig(Section):
    """Craters: power-law size-frequency near the lunar equilibrium density."""
    equilibrium_coeff_per_m2: float = Field(
        0.0794, ge=0,
        description="cumulative density N(>=D) = coeff * D^-slope [1/m^2], D in m (lunar equilibrium: 10^-1.1 per km^2 with D in km)",
    )
    density_fraction: float = Field(1.0, ge=0, description="fraction of the equilibrium density [-]")
    slope_index: float = Field(2.0, gt=0, description="cumulative size-frequency slope [-]")
    min_diameter_m: float = Field(1.0, gt=0, description="smallest crater in the scene [m] (issue: sizes ~1-30 m)")
    max_diameter_m: float = Field(30.0, gt=0, description="largest crater in the scene [m]")
    rimmed_fraction: float = Field(0.5, ge=0, le=1, description="fraction of craters with a raised rim [-]")
    depth_to_diameter: float = Field(0.1, ge=0, description="bowl depth over diameter [-]")
    rim_height_to_diameter: float = Field(0.03, ge=0, description="rim height over diameter, rimmed craters [-]")

    @model_validator(mode="after")
    def _range(self) -> "CraterConfig":
        self.require_above("max_diameter_m", "min_diameter_m")
        return self


class RockConfig(Section):
    """Rocks: ellipsoids with power-law sizes, clustered in fields."""
    density_per_m2: float = Field(0.02, ge=0, description="rocks with size >= min_size_m [1/m^2] (chosen: sparse, paper §3.1)")
    slope_index: float = Field(2.5, gt=0, description="cumulative size-frequency slope [-]")
    min_size_m: float = Field(0.2, gt=0, description="smallest rock (horizontal extent) [m] (issue: ~0.2-3 m)")
    max_size_m: float = Field(3.0, gt=0, description="largest rock [m]")
    n_fields: int = Field(6, ge=0, description="number of rock fields (clusters) [-]")
    field_radius_m: float = Field(15.0, gt=0, description="1-sigma radius of a rock field [m]")
    fraction_in_fields: float = Field(0.7, ge=0, le=1, description="fraction of rocks placed in fields [-]")
    aspect_y_range: Vec2 = Field((0.6, 1.0), description="size_y / size_x range [-]")
    aspect_z_range: Vec2 = Field((0.4, 0.8), description="size_z / size_x range [-]")
    burial_fraction: float = Field(0.3, ge=0, lt=1, description="fraction of a rock's height below the surface [-]")

    @model_validator(mode="after")
    def _range(self) -> "RockConfig":
        self.require_above("max_size_m", "min_size_m")
        return self


class OrbitalMapConfig(Section):
    """The prior orbital landmark map (1 m GSD) and its correlated error (paper eq. 9)."""
    min_crater_diameter_m: float = Field(2.0, gt=0, description="smallest crater resolved at 1 m GSD [m]")
    min_rock_size_m: float = Field(1.0, gt=0, description="smallest rock resolved at 1 m GSD, helped by its shadow [m]")
    sigma_m: Vec3 = Field((0.5, 0.5, 0.5), description="per-axis map position error sigma [m] (paper eq. 9, footnote 1)")
    rho_xy: float = Field(0.7, gt=-1, lt=1, description="horizontal error correlation [-] (paper footnote 1)")
    registration_bias_m: Vec3 = Field((0.0, 0.0, 0.0), description="common map offset [m]")
    size_sigma_rel: float = Field(0.05, ge=0, description="relative sigma of catalogued sizes [-]")
