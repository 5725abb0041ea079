"""scripts/ship_detector.py: a round's weights ship by the campaign rule, on campaigns written
with known RMSEs and a candidate of small stand-in files (the stage's export and calibration
have their own tests in test_detect.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mlla_graph import MllaError
from mlla_graph.config import config_from_dict, load_config
from mlla_graph.detect.yolo import WEIGHTS, sha256_of
from mlla_graph.eval.experiments import canonical_json, config_hash
from mlla_graph.eval.store import CampaignMeta, RunRecord, open_campaign

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "ship_detector.py"
ESTIMATORS = ("ekf+mlla", "graph+mlla-absolute")


def _weights_set(folder: Path, content: bytes, stamp: str | None = None) -> Path:
    """Stand-ins of the files that ship with weights (``content``), stamped with their
    checksum (or ``stamp``)."""
    from ship_detector import shipped_files

    folder.mkdir(parents=True, exist_ok=True)
    weights = folder / WEIGHTS.name
    weights.write_bytes(content)
    sha = stamp or sha256_of(weights)
    pt, onnx, onnx_json, int8, int8_json, calib = shipped_files(weights)
    onnx.write_bytes(b"onnx " + content)
    int8.write_bytes(b"int8 " + content)
    for f in (onnx_json, int8_json):
        f.write_text(json.dumps({"source_sha256": sha, "width_px": 768}) + "\n")
    calib.write_text(json.dumps({"source_sha256": sha, "classes": {}}) + "\n")
    (folder / "calibration.md").write_text(f"the held-out boxes of {content.decode()}\n")
    return weights


def _campaign(path: Path, weights: Path | None, rmse: dict[str, dict[int, float]], **more) -> Path:
    cfg = config_from_dict({"detector": {"source": "yolo", "yolo_weights": None if weights is None else str(weights)}, **more})
    with open_campaign(path, CampaignMeta(canonical_json(cfg), config_hash(cfg), None)) as store:
        store.add([RunRecord(seed, est, None, "h", "0.1.0", {"rmse_pos_m": x, "nees_pos_mean": 3.0, "n_fixes_accepted": 40,
                                                             "n_false_fixes_accepted": 1})
                   for est, by_seed in rmse.items() for seed, x in by_seed.items()])
    return path


def _rmse(first: int, base: float, step: float) -> dict[int, float]:
    """Five seeds from ``first``: RMSEs base, base + step, ... with a seed-to-seed scatter."""
    return {first + i: base + step * i + 0.01 * (i % 2) for i in range(5)}


@pytest.fixture
def world(tmp_path):
    """The shipped weights (a package folder), a candidate, docs/detector.md's copy, and the
    shipped weights' campaigns on seeds 70-79."""
    package = _weights_set(tmp_path / "package", b"old")
    cand = _weights_set(tmp_path / "cand", b"new").parent
    for name in ("BoxPR_curve.png", "confusion_matrix_normalized.png"):
        (cand / name).write_bytes(b"figure " + name.encode())
    doc = tmp_path / "docs" / "detector.md"
    (doc.parent / "detector").mkdir(parents=True)
    doc.write_text("# The image detector\n\n## Held-out frames\n\nthe old boxes\n\n## Rounds\n\nkept\n")
    a = [_campaign(tmp_path / f"a{s}", package, {e: _rmse(s, 0.30, 0.01) for e in ESTIMATORS}) for s in (70, 75)]
    return {"package": package, "cand": cand, "doc": doc, "a": a, "tmp": tmp_path}


def _b(world, ekf_shift: float, graph_shift: float, weights: Path | None = None, tag: str = "b", **more) -> list[Path]:
    w = world["cand"] / WEIGHTS.name if weights is None else weights
    return [_campaign(world["tmp"] / f"{tag}{s}", w, {"ekf+mlla": {k: x + ekf_shift for k, x in _rmse(s, 0.30, 0.01).items()},
                                                  "graph+mlla-absolute": {k: x + graph_shift
                                                                          for k, x in _rmse(s, 0.30, 0.01).items()}}, **more)
            for s in (70, 75)]


def _package_bytes(world) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(world["package"].parent.iterdir())}


def test_ships_when_neither_estimator_is_worse(world, capsys):
    from ship_detector import ship

    b = _b(world, -0.02, 0.0)  # graph level: not worse
    assert ship(world["cand"], world["a"], b, 10, package=world["package"], doc=world["doc"]) == 0
    assert sha256_of(world["package"]) == sha256_of(world["cand"] / WEIGHTS.name)
    from ship_detector import shipped_files

    assert all((world["package"].parent / f.name).read_bytes() == f.read_bytes()
               for f in shipped_files(world["cand"] / WEIGHTS.name))
    assert not list(world["package"].parent.glob(".*"))  # no hidden copies left
    text = world["doc"].read_text()
    assert "the held-out boxes of new" in text and "the old boxes" not in text and "## Rounds\n\nkept\n" in text
    assert (world["doc"].parent / "detector" / "shipped_pr_curve.png").read_bytes() == b"figure BoxPR_curve.png"
    out = capsys.readouterr().out
    assert "| ekf+mlla | 70-79 | 0.324 -> 0.304 | -0.020 +- 0.000 | 10 of 10 |" in out and "shipped" in out.splitlines()[-1]


@pytest.mark.parametrize(("ekf", "graph", "seeds", "why"), [
    (-0.02, 0.004, 10, "graph+mlla-absolute: +0.004 +- 0.000 m against the shipped weights (better in 0 of 10)"),
    (-0.02, -0.02, 11, "ekf+mlla: 10 paired seeds, the rule needs 11"),
])
def test_refuses_when_the_rule_does_not_hold(world, capsys, ekf, graph, seeds, why):
    from ship_detector import ship

    before, doc = _package_bytes(world), world["doc"].read_text()
    assert ship(world["cand"], world["a"], _b(world, ekf, graph), seeds, package=world["package"], doc=world["doc"]) == 1
    assert capsys.readouterr().out.splitlines()[-1] == f"not shipped: {why}"
    assert _package_bytes(world) == before and world["doc"].read_text() == doc


def test_campaigns_must_be_of_the_weights_they_compare(world):
    from ship_detector import ship

    def refused(b, match, a=None, cand=None):
        before = _package_bytes(world)
        with pytest.raises(MllaError, match=match):
            ship(cand or world["cand"], a or world["a"], b, 10, package=world["package"], doc=world["doc"])
        assert _package_bytes(world) == before

    other = _weights_set(world["tmp"] / "other", b"other")
    refused(_b(world, -0.1, -0.1, weights=other), "b70: ran .*other/yolo26n_lunar.pt, not the candidate's")
    a_other = [_campaign(world["tmp"] / f"ao{s}", other, {e: _rmse(s, 0.3, 0.01) for e in ESTIMATORS}) for s in (70, 75)]
    refused(_b(world, -0.1, -0.1, tag="bo"), "ao70: ran .*other/yolo26n_lunar.pt, not the shipped weights", a=a_other)
    b = [_campaign(world["tmp"] / "bx70", world["cand"] / WEIGHTS.name, {e: _rmse(70, 0.2, 0.01) for e in ESTIMATORS},
                   mlla={"ambiguity_ratio": 7.0}), _b(world, -0.1, -0.1, tag="bm")[1]]
    refused(b, "bm75: configured otherwise than .*bx70 beyond the weights \\(in mlla\\)")
    stale = _weights_set(world["tmp"] / "stale", b"stale", stamp="0" * 64)
    refused(_b(world, -0.1, -0.1, weights=stale, tag="bs"), "yolo26n_lunar.onnx.json: stamped for other weights "
            "\\(000000000000\\)", cand=stale.parent)


def test_cli_errors_are_one_line_with_exit_2(world, tmp_path):
    from tests.test_cli import assert_one_line_error

    def run(*argv):
        return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, cwd=tmp_path)

    (world["cand"] / "yolo26n_lunar.int8.onnx").unlink()
    assert_one_line_error(run("ship", "--candidate", str(world["cand"]), "--a", *map(str, world["a"]), "--b", "x"),
                          "--candidate", "no yolo26n_lunar.int8.onnx")
    assert_one_line_error(run("stage", "--weights", str(tmp_path / "none.pt"), "--out", str(tmp_path / "c")),
                          "--weights", "none.pt: no such file")
    assert_one_line_error(run("stage", "--weights", str(WEIGHTS), "--out", str(tmp_path / "c"), "--val", str(tmp_path)),
                          "--val", "BoxPR_curve.png")
    assert_one_line_error(run("stage", "--weights", str(WEIGHTS), "--out", str(world["cand"])), "cand: already exists")
    assert not (tmp_path / "c").exists()


def test_a_checkpoint_is_stripped_and_a_stripped_one_copied(tmp_path):
    import torch
    from ship_detector import stripped

    stripped(WEIGHTS, tmp_path / "copy.pt")
    assert sha256_of(tmp_path / "copy.pt") == sha256_of(WEIGHTS)
    ckpt = torch.load(WEIGHTS, map_location="cpu", weights_only=False)
    model = ckpt["model"]
    ckpt.update(ema=model, optimizer={"state": {}, "param_groups": []}, model=None)  # a round's last.pt
    torch.save(ckpt, tmp_path / "last.pt")
    stripped(tmp_path / "last.pt", tmp_path / "stripped.pt")
    out = torch.load(tmp_path / "stripped.pt", map_location="cpu", weights_only=False)
    assert out["optimizer"] is None and out["ema"] is None
    a, b = model.state_dict(), out["model"].state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(MllaError, match="bad.pt: not a checkpoint"):
        stripped(tmp_path / "bad.pt", tmp_path / "x.pt")


def test_the_campaign_overlay_is_the_yolo_campaign_with_the_candidates_weights(tmp_path):
    from ship_detector import CAMPAIGN, campaign_overlay

    path = tmp_path / "campaign.yaml"
    path.write_text(campaign_overlay(tmp_path / "cand" / WEIGHTS.name))
    cfg, yolo = load_config(path), load_config(CAMPAIGN)
    assert cfg.detector.yolo_weights == str(tmp_path / "cand" / WEIGHTS.name)
    assert cfg.model_copy(update={"detector": cfg.detector.model_copy(update={"yolo_weights": None})}) == yolo
    assert yaml.safe_load(path.read_text())["camera"] == {"frame_rate_hz": 1.0}
