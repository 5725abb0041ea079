"""scripts/ship_detector.py: a round's weights ship by the campaign rule, on campaigns written
with known RMSEs and a candidate of small stand-in files (the stage's export and calibration
have their own tests in test_detect.py)."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mlla_graph import MllaError
from mlla_graph.config import config_from_dict, load_config
from mlla_graph.detect.yolo import WEIGHTS, sha256_of
from mlla_graph.eval.experiments import canonical_json, config_hash, inputs_json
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
    from mlla_graph.detect.calibration import calibration_path

    shipped = json.loads(calibration_path(WEIGHTS).read_text())  # a real calibration, restamped
    calib.write_text(json.dumps({**shipped, "source_sha256": sha}, indent=1) + "\n")
    (folder / "calibration.md").write_text(f"the held-out boxes of {content.decode()}\n")
    return weights


def _campaign(path: Path, read: Path, rmse: dict[str, dict[int, float]], named: Path | None = None, **more) -> Path:
    """A YOLO campaign (configs/paper_yolo.yaml and ``more``, ``detector.yolo_weights``
    ``named``) whose runs read the files of the weights ``read``, with these RMSEs."""
    from ship_detector import CAMPAIGN

    spec = yaml.safe_load(CAMPAIGN.read_text())
    spec["detector"]["yolo_weights"] = None if named is None else str(named)
    for section, keys in more.items():
        spec.setdefault(section, {}).update(keys)
    cfg = config_from_dict(spec)
    as_run = cfg.model_copy(update={"detector": cfg.detector.model_copy(update={"yolo_weights": str(read)})})
    with open_campaign(path, CampaignMeta(canonical_json(cfg), config_hash(cfg), None, inputs_json([(None, as_run)]))) as store:
        store.add([RunRecord(seed, est, None, "h", "0.1.0", {"rmse_pos_m": x, "nees_pos_mean": 3.0, "n_fixes_accepted": 40,
                                                             "n_false_fixes_accepted": 1})
                   for est, by_seed in rmse.items() for seed, x in by_seed.items()])
    return path


def _rmse(first: int, shift: float = 0.0) -> dict[int, float]:
    """Five seeds from ``first``: RMSEs 0.30, 0.32, 0.32, 0.34, 0.34 (plus ``shift``)."""
    return {first + i: 0.30 + 0.01 * i + 0.01 * (i % 2) + shift for i in range(5)}


@pytest.fixture
def world(tmp_path):
    """The shipped weights (a package folder), a candidate, docs/detector.md's copy, and the
    shipped weights' campaigns on seeds 70-79 (``detector.yolo_weights`` null, as the YOLO
    campaign runs them)."""
    package = _weights_set(tmp_path / "package", b"old")
    (package.parent / "labels.calibration.json").write_text("{}\n")  # the folder's other files travel along
    cand = _weights_set(tmp_path / "cand", b"new").parent
    for name in ("BoxPR_curve.png", "confusion_matrix_normalized.png"):
        (cand / name).write_bytes(b"figure " + name.encode())
    doc = tmp_path / "docs" / "detector.md"
    (doc.parent / "detector").mkdir(parents=True)
    doc.write_text("# The image detector\n\n## Held-out frames\n\nthe old boxes\n\n## Rounds\n\nkept\n")
    a = [_campaign(tmp_path / f"a{s}", package, {e: _rmse(s) for e in ESTIMATORS}) for s in (70, 75)]
    return {"package": package, "cand": cand, "doc": doc, "a": a, "tmp": tmp_path}


def _b(world, ekf: float, graph: float, read: Path | None = None, tag: str = "b", **more) -> list[Path]:
    read = world["cand"] / WEIGHTS.name if read is None else read
    return [_campaign(world["tmp"] / f"{tag}{s}", read, {"ekf+mlla": _rmse(s, ekf), "graph+mlla-absolute": _rmse(s, graph)},
                      named=read, **more) for s in (70, 75)]


def _package_bytes(world) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(world["package"].parent.iterdir())}


def _ship(world, b, a=None, cand=None, min_seeds=10):
    from ship_detector import ship

    return ship(cand or world["cand"], a or world["a"], b, min_seeds, package=world["package"], doc=world["doc"])


def test_ships_when_neither_estimator_is_worse(world, capsys):
    from ship_detector import shipped_files

    assert _ship(world, _b(world, -0.02, 0.0)) == 0  # graph level: not worse
    assert all((world["package"].parent / f.name).read_bytes() == f.read_bytes()
               for f in shipped_files(world["cand"] / WEIGHTS.name))
    assert (world["package"].parent / "labels.calibration.json").read_text() == "{}\n"
    assert sorted(f.name for f in world["tmp"].iterdir() if f.name.startswith(".")) == []  # no copies left beside it
    text = world["doc"].read_text()
    assert "the held-out boxes of new" in text and "the old boxes" not in text and "## Rounds\n\nkept\n" in text
    assert (world["doc"].parent / "detector" / "shipped_pr_curve.png").read_bytes() == b"figure BoxPR_curve.png"
    out = capsys.readouterr().out
    assert "| ekf+mlla | 70-79 | 0.324 -> 0.304 | -0.020 +- 0.000 | 10 of 10 |" in out and "shipped" in out.splitlines()[-1]


def test_refuses_when_the_rule_does_not_hold(world, capsys):
    def refused(b, why, min_seeds=10):
        before, doc = _package_bytes(world), world["doc"].read_text()
        assert _ship(world, b, min_seeds=min_seeds) == 1
        assert capsys.readouterr().out.splitlines()[-1] == f"not shipped: {why}"
        assert _package_bytes(world) == before and world["doc"].read_text() == doc

    refused(_b(world, -0.02, 0.004), "graph+mlla-absolute: +0.004 +- 0.000 m against the shipped weights (better in 0 of 10)")
    refused(_b(world, -0.02, -0.02, tag="s"), "ekf+mlla: 10 paired seeds, the rule needs 11", min_seeds=11)
    refused(_b(world, float("nan"), -0.02, tag="n"), "ekf+mlla: +nan +- nan m against the shipped weights (better in 0 of 10)")
    one = [_campaign(world["tmp"] / f"o{s}", world["cand"] / WEIGHTS.name, {"ekf+mlla": _rmse(s, -0.1)}) for s in (70, 75)]
    refused(one, "no graph+mlla-absolute on both sides (the rule judges ekf+mlla and graph+mlla-absolute)")


def test_campaigns_must_have_read_the_files_they_compare(world):
    def refused(b, match, a=None, cand=None, min_seeds=10):
        before = _package_bytes(world)
        with pytest.raises(MllaError, match=match):
            _ship(world, b, a=a, cand=cand, min_seeds=min_seeds)
        assert _package_bytes(world) == before

    other = _weights_set(world["tmp"] / "other", b"other")
    refused(_b(world, -0.1, -0.1, read=other, tag="bo"), "bo70: its runs read other files than the candidate's .*: "
            "detector_calibration, detector_model, detector_weights")
    stale = [_campaign(world["tmp"] / f"ao{s}", other, {e: _rmse(s) for e in ESTIMATORS}) for s in (70, 75)]
    refused(_b(world, -0.1, -0.1), "ao70: its runs read other files than the shipped weights", a=stale)
    calib = world["cand"] / "yolo26n_lunar.calibration.json"
    b = _b(world, -0.1, -0.1, tag="bc")
    calib.write_text(calib.read_text().replace('"classes"', '"refitted": 1, "classes"'))  # recalibrated since
    refused(b, "bc70: its runs read other files than the candidate's .*: detector_calibration$")
    refused(_b(world, -0.1, -0.1, tag="bm", mlla={"ambiguity_ratio": 7.0}),
            "bm70: not the YOLO campaign \\(paper_yolo.yaml\\) beyond the weights: its mlla differ")
    with sqlite3.connect(world["a"][1] / "results.sqlite") as conn:
        conn.execute("DELETE FROM meta WHERE key = 'inputs_json'")
    refused(b, "a75: written before campaigns recorded the files their runs read; rerun it")
    stale = _weights_set(world["tmp"] / "stale", b"stale", stamp="0" * 64)
    for name in ("BoxPR_curve.png", "confusion_matrix_normalized.png"):
        (stale.parent / name).write_bytes(b"figure")
    refused(b, "yolo26n_lunar.onnx.json: stamped for other weights \\(000000000000\\)", cand=stale.parent)
    refused(b, "--min-seeds 5: the rule needs at least 10", min_seeds=5)
    wide = _weights_set(world["tmp"] / "wide", b"wide")
    calib = wide.with_suffix(".calibration.json")
    calib.write_text(calib.read_text().replace('"imgsz": 768', '"imgsz": 640'))
    for name in ("BoxPR_curve.png", "confusion_matrix_normalized.png"):
        (wide.parent / name).write_bytes(b"figure")
    refused(b, "wide/yolo26n_lunar.calibration.json: not fitted at the YOLO campaign's width 768 px below the sky",
            cand=wide.parent)


def test_cli_errors_are_one_line_with_exit_2(world, tmp_path):
    from tests.test_cli import assert_one_line_error

    def run(*argv):
        return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, cwd=tmp_path)

    (world["cand"] / "yolo26n_lunar.int8.onnx").unlink()
    assert_one_line_error(run("ship", "--candidate", str(world["cand"]), "--a", *map(str, world["a"]), "--b", "x"),
                          "--candidate", "no yolo26n_lunar.int8.onnx")
    val = str(world["cand"])  # it holds the two figures
    assert_one_line_error(run("stage", "--weights", str(tmp_path / "none.pt"), "--out", str(tmp_path / "c"), "--val", val),
                          "--weights", "none.pt: no such file")
    assert_one_line_error(run("stage", "--weights", str(WEIGHTS), "--out", str(tmp_path / "c"), "--val", str(tmp_path)),
                          "--val", "BoxPR_curve.png")
    assert_one_line_error(run("stage", "--weights", str(WEIGHTS), "--out", str(tmp_path / "c"), "--val", val,
                              "--boxes", str(tmp_path / "none" / "boxes.npz")), "--boxes", "not a file in an existing folder")
    assert_one_line_error(run("stage", "--weights", str(WEIGHTS), "--out", str(world["cand"]), "--val", val),
                          "cand: already exists")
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


def test_a_failed_copy_leaves_the_package_folder_as_it_was(tmp_path):
    from ship_detector import replace_folder

    folder = tmp_path / "weights"
    folder.mkdir()
    (folder / "a.pt").write_bytes(b"old")
    with pytest.raises(FileNotFoundError):
        replace_folder(folder, [(tmp_path / "new.pt", folder / "a.pt"), (tmp_path / "missing.json", folder / "a.json")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["weights"] and (folder / "a.pt").read_bytes() == b"old"
    (tmp_path / "new.pt").write_bytes(b"new")
    replace_folder(folder, [(tmp_path / "new.pt", folder / "a.pt")])
    assert (folder / "a.pt").read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["new.pt", "weights"]
    (tmp_path / ".weights.shipped").mkdir()
    with pytest.raises(MllaError, match="weights.shipped: left by an interrupted ship"):
        replace_folder(folder, [(tmp_path / "new.pt", folder / "a.pt")])


def test_a_failed_swap_puts_the_old_folder_back(tmp_path, monkeypatch):
    import os

    import ship_detector

    folder = tmp_path / "weights"
    folder.mkdir()
    (folder / "a.pt").write_bytes(b"old")
    (tmp_path / "new.pt").write_bytes(b"new")
    rename, calls = os.rename, []

    def second_fails(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise OSError("disk gone")
        rename(src, dst)

    monkeypatch.setattr(ship_detector.os, "rename", second_fails)
    with pytest.raises(OSError, match="disk gone"):
        ship_detector.replace_folder(folder, [(tmp_path / "new.pt", folder / "a.pt")])
    assert (folder / "a.pt").read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["new.pt", "weights"]


def test_only_the_rules_estimators_are_judged_and_a_bad_record_is_refused(world, capsys):
    from mlla_graph import DataError

    extra = {"ekf+mlla": _rmse(70, -0.02), "graph+mlla-absolute": _rmse(70, -0.02), "graph+mlla": _rmse(70, 0.5)}
    b = [_campaign(world["tmp"] / "x70", world["cand"] / WEIGHTS.name, extra, named=world["cand"] / WEIGHTS.name),
         _b(world, -0.02, -0.02, tag="x")[1]]
    a = [_campaign(world["tmp"] / "ax70", world["package"], {**{e: _rmse(70) for e in ESTIMATORS}, "graph+mlla": _rmse(70)}),
         world["a"][1]]
    before = _package_bytes(world)
    with sqlite3.connect(a[1] / "results.sqlite") as conn:
        conn.execute("UPDATE meta SET value = '[1, 2]' WHERE key = 'inputs_json'")
    with pytest.raises(DataError, match="a75: inputs_json is not a JSON object of files"):
        _ship(world, b, a=a)
    assert _package_bytes(world) == before
    a[1] = _campaign(world["tmp"] / "ax75", world["package"], {e: _rmse(75) for e in ESTIMATORS})
    assert _ship(world, b, a=a) == 0  # graph+mlla's +0.5 m on five seeds is not the rule's
    assert "| graph+mlla | 70-74 |" in capsys.readouterr().out
