"""Landmarks: power-law sizes, crater and rock sampling, the assembled scene."""

from __future__ import annotations

import numpy as np
import pytest

from mlla_graph.config import Config, CraterConfig, RockConfig
from mlla_graph.random_streams import spawn_streams
from mlla_graph.types import LandmarkClass, Landmarks
from mlla_graph.world.landmarks import expected_crater_count, sample_craters, sample_power_law, sample_rocks
from mlla_graph.world.scene import Scene, generate_scene
from mlla_graph.world.terrain import Terrain, crater_shape, generate_relief


@pytest.fixture(scope="module")
def scene() -> Scene:
    return generate_scene(Config(), spawn_streams(11))


def _flat_terrain(size_m: float = 250.0) -> Terrain:
    x = np.linspace(-0.5 * size_m, 0.5 * size_m, 126)
    return Terrain.from_heights(x, x, np.zeros((len(x), len(x))))


def test_power_law_bounds_and_slope_recovered():
    slope, lo, hi = 2.0, 1.0, 30.0
    d = sample_power_law(200_000, lo, hi, slope, np.random.default_rng(0))
    assert d.min() >= lo and d.max() <= hi
    # The empirical cumulative count N(>=D) against the truncated law at a few sizes.
    for size in (1.5, 3.0, 10.0):
        expected = (size**-slope - hi**-slope) / (lo**-slope - hi**-slope)
        assert np.mean(d >= size) == pytest.approx(expected, rel=0.03)
    # Log-log slope of N(>=D) over a decade well inside the truncation.
    sizes = np.array([1.2, 2.0, 4.0])
    frac = np.array([np.mean(d >= s) for s in sizes]) - (hi**-slope) / (lo**-slope - hi**-slope)
    fitted = -np.polyfit(np.log(sizes), np.log(frac), 1)[0]
    assert fitted == pytest.approx(slope, rel=0.03)


def test_power_law_rejects_bad_parameters():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        sample_power_law(10, 2.0, 1.0, 2.0, rng)
    with pytest.raises(ValueError):
        sample_power_law(-1, 1.0, 2.0, 2.0, rng)


def test_crater_count_near_expectation():
    cfg = CraterConfig()
    terrain = _flat_terrain()
    expected = expected_crater_count(cfg, 250.0 * 250.0)
    assert expected == pytest.approx(4957.2, abs=0.5)
    counts = [len(sample_craters(cfg, terrain, np.random.default_rng(s))) for s in range(5)]
    assert abs(np.mean(counts) - expected) < 3.0 * np.sqrt(expected / 5)
    half = cfg.model_copy(update={"density_fraction": 0.5})
    n_half = len(sample_craters(half, terrain, np.random.default_rng(0)))
    assert abs(n_half - 0.5 * expected) < 4.0 * np.sqrt(0.5 * expected)


def test_craters_fields(scene):
    c = scene.craters
    n = len(c)
    np.testing.assert_array_equal(c.id, np.arange(n))
    assert set(np.unique(c.cls)) == {LandmarkClass.CRATER_RIMMED, LandmarkClass.CRATER_FLAT}
    assert np.mean(c.cls == LandmarkClass.CRATER_RIMMED) == pytest.approx(0.5, abs=0.03)
    np.testing.assert_array_equal(c.size_m[:, 0], c.size_m[:, 1])
    np.testing.assert_array_equal(c.size_m[:, 2], 0.0)
    assert c.size_m[:, 0].min() >= 1.0 and c.size_m[:, 0].max() <= 30.0
    assert np.all(np.abs(c.position_m[:, :2]) <= 125.0)


def test_crater_rim_plane_is_the_surface_without_its_own_bowl(scene):
    # Carved height at the centre = rim plane - own depth (the other craters are in the rim plane).
    cfg = CraterConfig()
    c = scene.craters
    depth, _, _ = crater_shape(c, cfg)
    big = c.size_m[:, 0] > 8.0  # well resolved by the 0.5 m DEM
    h = scene.terrain.height(c.position_m[big, 0], c.position_m[big, 1])
    err = np.abs(h - (c.position_m[big, 2] - depth[big]))
    # Small craters near a centre are only coarsely resolved by the DEM, hence the tail.
    assert np.median(err) < 0.005 and np.percentile(err, 90) < 0.03
    # Craters lying in larger ones sit below the relief (by decimetres for some).
    relief = generate_relief(Config().scene, spawn_streams(11)["terrain"])
    offset = c.position_m[:, 2] - relief.height(c.position_m[:, 0], c.position_m[:, 1])
    assert offset.min() < -0.2 and offset.max() > 0.05  # in bowls and on rims


def test_rocks_fields(scene):
    cfg = RockConfig()
    r = scene.rocks
    n = len(r)
    assert abs(n - cfg.density_per_m2 * 250.0**2) < 4.0 * np.sqrt(cfg.density_per_m2 * 250.0**2)
    np.testing.assert_array_equal(r.id, len(scene.craters) + np.arange(n))
    assert np.all(r.cls == LandmarkClass.ROCK)
    long = r.horizontal_size_m
    short = np.minimum(r.size_m[:, 0], r.size_m[:, 1])
    assert long.min() >= cfg.min_size_m and long.max() <= cfg.max_size_m
    assert np.all(short / long >= cfg.aspect_y_range[0] - 1e-12)
    z_ratio = r.size_m[:, 2] / long
    assert z_ratio.min() >= cfg.aspect_z_range[0] and z_ratio.max() <= cfg.aspect_z_range[1]
    assert 0.4 < np.mean(r.size_m[:, 0] > r.size_m[:, 1]) < 0.6  # long axis along x or y
    ground = scene.terrain.height(r.position_m[:, 0], r.position_m[:, 1])
    np.testing.assert_allclose(r.position_m[:, 2], ground + (0.5 - cfg.burial_fraction) * r.size_m[:, 2], atol=1e-12)


def test_rock_fields_cluster_rocks():
    """Counts in 10 m cells are over-dispersed (variance >> mean) with fields, Poisson without."""
    terrain = _flat_terrain()

    def dispersion(cfg: RockConfig) -> float:
        rocks = sample_rocks(cfg, terrain, np.random.default_rng(5))
        counts, _, _ = np.histogram2d(rocks.position_m[:, 0], rocks.position_m[:, 1], bins=25, range=[[-125, 125]] * 2)
        return counts.var() / counts.mean()

    assert dispersion(RockConfig()) > 5.0
    assert dispersion(RockConfig(fraction_in_fields=0.0)) == pytest.approx(1.0, abs=0.25)


def test_generate_scene_is_deterministic_and_uses_its_streams():
    cfg = Config(scene={"size_m": (80.0, 80.0)})
    a = generate_scene(cfg, spawn_streams(3))
    b = generate_scene(cfg, spawn_streams(3))
    np.testing.assert_array_equal(a.terrain.heights_m, b.terrain.heights_m)
    np.testing.assert_array_equal(a.landmarks.position_m, b.landmarks.position_m)
    np.testing.assert_array_equal(a.landmarks.size_m, b.landmarks.size_m)
    # Changing only the rock stream leaves terrain and craters bit-identical.
    streams = spawn_streams(3)
    streams["rocks"] = np.random.default_rng(999)
    c = generate_scene(cfg, streams)
    np.testing.assert_array_equal(c.terrain.heights_m, a.terrain.heights_m)
    np.testing.assert_array_equal(c.craters.position_m, a.craters.position_m)
    assert not np.array_equal(c.rocks.position_m[:5], a.rocks.position_m[:5])
    with pytest.raises(ValueError, match="random streams"):
        generate_scene(cfg, {"terrain": np.random.default_rng(0)})


def test_scene_landmarks_concat_and_validation(scene):
    lm = scene.landmarks
    assert len(lm) == len(scene.craters) + len(scene.rocks)
    assert len(np.unique(lm.id)) == len(lm)
    some_craters = scene.craters.subset(np.arange(3))
    with pytest.raises(ValueError, match="not ROCK"):
        Scene(terrain=scene.terrain, craters=scene.craters, rocks=some_craters)
    rocks_with_crater_ids = Landmarks(
        id=some_craters.id, cls=scene.rocks.cls[:3], position_m=scene.rocks.position_m[:3], size_m=scene.rocks.size_m[:3]
    )
    with pytest.raises(ValueError, match="unique"):
        Scene(terrain=scene.terrain, craters=scene.craters, rocks=rocks_with_crater_ids)
    with pytest.raises(ValueError, match="Terrain"):
        Scene(terrain=None, craters=scene.craters, rocks=scene.rocks)
