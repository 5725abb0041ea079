"""Labels from what the image shows: the renderer's instance and incidence buffers
(sim/render.py), the label rule (sim/labels.py) and the data set writer
(scripts/detector_data.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mlla_graph.config import Config
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.sim.labels import LabelRule, image_labels
from mlla_graph.sim.render import RenderedFrame
from mlla_graph.types import LandmarkClass, Landmarks

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


@pytest.fixture(scope="module")
def rendered(rendered_frame_100):
    return rendered_frame_100[3]


@pytest.fixture(scope="module")
def detector_set(tmp_path_factory):
    """scripts/detector_data.py's set of seed 1 (training, its own sun) and seed 0 (validation),
    every 700th frame: (its folder, the images per split)."""
    from detector_data import write_detector_set

    out = tmp_path_factory.mktemp("data")
    return out, write_detector_set(Config(), {"train": [1], "val": [0]}, 700, out)


def test_instance_buffer_names_the_landmark_each_pixel_shows(paper, rendered):
    """Sky: no id, no incidence. Rock pixels: a rock's id, the rock nearer than the terrain
    behind it. Crater pixels: the back-projected ground point lies within the crater's rim
    circle (up to the raster's half cell plus the depth map's own resolution)."""
    fr, cam, scene = rendered, paper.dataset.camera, paper.scene
    sky = np.isnan(fr.depth_m)
    assert sky.any() and np.all(fr.instance[sky] == -1) and np.all(np.isnan(fr.incidence[sky]))
    assert np.all(np.isfinite(fr.incidence[~sky])) and (fr.incidence[~sky] == 0.0).any()
    rocks, craters = set(scene.rocks.id.tolist()), {int(i): k for k, i in enumerate(scene.craters.id)}
    ids = set(np.unique(fr.instance).tolist()) - {-1}
    assert ids & rocks and len(set(ids) & set(craters)) >= 10
    R, p = quat_to_matrix(paper.dataset.groundtruth.q_BtoG[100]), paper.dataset.groundtruth.p_BinG_m[100]
    R_CtoG, p_C = cam.pose_in_G(R, p)
    np.testing.assert_allclose(fr.p_CinG_m, p_C)
    v, u = np.nonzero(np.isin(fr.instance, list(craters)) & (fr.depth_m < 30.0))
    ray = np.stack([(u + 0.5 - cam.cx_px) / cam.focal_px, (v + 0.5 - cam.cy_px) / cam.focal_px, np.ones(len(u))], axis=1)
    ground = p_C + (ray * fr.depth_m[v, u, None]) @ R_CtoG.T
    k = np.array([craters[int(i)] for i in fr.instance[v, u]])
    rho = np.hypot(*(ground[:, :2] - scene.craters.position_m[k, :2]).T) / (0.5 * scene.craters.size_m[k, 0])
    assert len(rho) > 500 and np.percentile(rho, 99) < 1.1


def _frame(instance, incidence):
    inst = np.asarray(instance, dtype=np.int32)
    return RenderedFrame(image=np.zeros(inst.shape, np.uint8), depth_m=np.ones(inst.shape, np.float32), instance=inst,
                         incidence=np.asarray(incidence, np.float32), p_CinG_m=np.zeros(3))


def test_the_label_rule_keeps_what_shows_a_signature():
    """A 40 x 60 frame at a 10 deg sun (level incidence 0.174; lit wall >= 0.347): id 5 (20 px,
    10 in shadow) is a label with its tight box; id 6 (20 px, lit like level ground) and
    id 7 (12 px, all in shadow) are not; id 8, a crater around the camera, is not; id 9 (a
    rock, 16 px, 8 lit walls) is."""
    inst = np.full((40, 60), -1)
    mu0 = np.full((40, 60), 0.17)
    inst[10:12, 20:30] = 5
    mu0[10:11, 20:30] = 0.0
    inst[20:22, 0:10] = 6
    inst[30:32, 40:46] = 7
    mu0[30:32, 40:46] = 0.0
    inst[0:2, 0:2] = 8
    mu0[0:2, 0:2] = 0.0
    inst[35:39, 50:54] = 9
    mu0[35:37, 50:54] = 0.5
    lm = Landmarks(id=np.array([5, 6, 7, 8, 9]), cls=np.array([0, 1, 0, 1, 2], dtype=np.int8),
                   position_m=np.array([[50.0, 0, 0], [60, 0, 0], [70, 0, 0], [1.0, 1.0, 0], [80, 0, 0]]),
                   size_m=np.array([[4.0, 4, 0], [4, 4, 0], [4, 4, 0], [3, 3, 0], [1, 1, 1]]))
    labels = image_labels(_frame(inst, mu0), lm, 10.0, LabelRule(min_pixels=16, min_signature_px=8, lit_ratio=2.0))
    assert labels.id.tolist() == [5, 9]
    assert labels.cls.tolist() == [LandmarkClass.CRATER_RIMMED, LandmarkClass.ROCK]
    np.testing.assert_array_equal(labels.box_px, [[20, 10, 30, 12], [50, 35, 54, 39]])
    assert labels.n_pixels.tolist() == [20, 16] and labels.n_signature.tolist() == [10, 8]
    # A lit wall is a signature above lit_ratio sin(sun elevation) = 0.347: id 9's at 0.34 is not, at 0.35 it is.
    for lit, kept in ((0.34, [5]), (0.35, [5, 9])):
        mu0[35:37, 50:54] = lit
        rule = LabelRule(min_pixels=16, min_signature_px=8, lit_ratio=2.0)
        assert image_labels(_frame(inst, mu0), lm, 10.0, rule).id.tolist() == kept
    assert len(image_labels(_frame(np.full((4, 4), -1), np.zeros((4, 4))), lm, 10.0)) == 0
    with pytest.raises(ValueError, match=r"instance ids \[11\]"):
        image_labels(_frame(np.full((4, 4), 11), np.zeros((4, 4))), lm, 10.0)
    with pytest.raises(ValueError, match="LabelRule"):
        LabelRule(lit_ratio=1.0)


def test_labels_of_a_rendered_frame_are_near_and_visible(paper, rendered):
    """The paper frame at 20 s: every label has its pixels and a signature; the near
    semantic-camera craters (< 20 m) that the image shows are labelled."""
    labels = image_labels(rendered, paper.scene.landmarks, Config().render.sun_elevation_deg)
    assert len(labels) >= 10 and np.all(labels.n_pixels >= 16) and np.all(labels.n_signature >= 8)
    w, h = labels.box_px[:, 2] - labels.box_px[:, 0], labels.box_px[:, 3] - labels.box_px[:, 1]
    assert np.all(w * h >= labels.n_pixels)
    frame = min(paper.dataset.frames, key=lambda f: abs(f.t_s - paper.dataset.groundtruth.t_s[100]))
    near = {d.true_id for d in frame.detections if d.true_id >= 0 and d.range_m < 20.0}
    shown = near & set(np.unique(rendered.instance).tolist())
    labelled = shown & set(labels.id.tolist())
    print(f"\n{len(near)} semantic detections within 20 m, {len(shown)} with pixels, {len(labelled)} labelled")
    assert len(shown) >= 5 and len(labelled) >= 0.8 * len(shown)


def test_write_detector_set(detector_set):
    """One training and one validation seed, two frames each: JPEG images with label
    files, the training seed under its own sun, data.yaml naming the classes, and the
    survival counts per range band."""
    import yaml
    from detector_data import label_lines, seed_range, sun_of

    assert seed_range("3-5,9") == [3, 4, 5, 9]
    el, az = sun_of(1001)
    assert 5.0 <= el <= 15.0 and 0.0 <= az < 360.0 and sun_of(1001) == (el, az) != sun_of(1002)
    data, counts = detector_set
    assert counts == {"train": 2, "val": 2}
    for split in ("train", "val"):
        images = sorted(p.stem for p in (data / "images" / split).glob("*.jpg"))
        assert images == sorted(p.stem for p in (data / "labels" / split).glob("*.txt")) and len(images) == 2
    rows = np.loadtxt(data / "labels" / "val" / "s0_f00000.txt", ndmin=2)
    assert rows.shape[0] >= 3 and rows.shape[1] == 5 and np.all((rows[:, 1:] >= 0) & (rows[:, 1:] <= 1))
    assert set(rows[:, 0]) <= {0, 1, 2}
    assert yaml.safe_load((data / "data.yaml").read_text())["names"] == {0: "crater_rimmed", 1: "crater_flat", 2: "rock"}
    surv = json.loads((data / "survival.json").read_text())
    assert len(surv["bands_m"]) == len(surv["semantic"]) == 6 and sum(surv["semantic"]) > 50
    assert all(0 <= k <= n for k, n in zip(surv["labelled"], surv["semantic"])) and surv["labelled"][0] > 0
    from mlla_graph.sim.labels import Labels

    one = Labels(np.array([3]), np.array([2], np.int8), np.array([[64.0, 48.0, 128.0, 96.0]]), np.array([9]), np.array([9]))
    assert label_lines(one, 640, 480) == ["2 0.150000 0.150000 0.100000 0.100000"]


def test_a_tiny_training_round(detector_set, tmp_path, capsys, monkeypatch):
    """scripts/train_detector.py end to end on two training and two validation frames at
    160 px for one epoch, validated at 192 px: the round's row names its data and epochs and goes under the rounds
    table of the doc (a copy of docs/detector.md here), numbered after its last row (other tables name rounds too),
    the campaign rule to decide its shipping; the package's weights are untouched. It trains on the set as scripts/device_round.py packs it for the device
    machine (grey JPEG, a data.yaml whose path is relative to it) and without polars, which that machine lacks: the
    checkpoint keeps the epoch's results read with the csv module."""
    import subprocess

    import torch
    import train_detector
    from device_round import pack
    from train_detector import DOC, ROUND_ROW, main

    from mlla_graph.detect.yolo import WEIGHTS, sha256_of

    before = (sha256_of(WEIGHTS), DOC.read_text())
    subprocess.run(["git", "init", "-q", str(tmp_path / "repo")], check=True)  # nothing else travels
    packed = pack(detector_set[0] / "data.yaml", tmp_path / "round", 62.0, wheels=False, root=tmp_path / "repo")
    assert packed["quality"] == 95 and packed["images"] == {"train": 2, "val": 2}
    monkeypatch.setitem(sys.modules, "polars", None)  # `import polars` fails
    monkeypatch.chdir(tmp_path)
    doc = tmp_path / "detector.md"
    doc.write_text(before[1])
    monkeypatch.setattr(train_detector, "DOC", doc)
    main(["--data", "round/data/data.yaml", "--epochs", "1", "--imgsz", "160", "--val-imgsz", "192", "--batch", "2",
          "--work", str(tmp_path / "work"), "--threads", "1"])
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| R")][-1]
    cells = [c.strip() for c in row.strip("|").split("|")]
    rounds = len(ROUND_ROW.findall(before[1]))
    assert cells[0] == f"R{rounds + 1}" and before[1].count("\n| R") > rounds
    assert cells[2:7] == ["shipped", "cpu", "2 / 2", "1", "160 (val 192)"]
    assert 0.0 <= float(cells[8]) <= 1.0 and cells[-1].startswith("no: the campaign rule decides (the shipped weights: 0.")
    table = doc.read_text().split("\n## Rounds\n", 1)[1].split("\n## ", 1)[0]
    assert table.rstrip().splitlines()[-1] == row and doc.read_text().count(row) == 1
    best = tmp_path / "work" / "train" / "weights" / "best.pt"
    assert torch.load(best, weights_only=False)["train_results"]["epoch"] == [1.0]
    assert (tmp_path / "work" / "val_new" / "BoxPR_curve.png").is_file()
    assert (sha256_of(WEIGHTS), DOC.read_text()) == before


def test_a_round_packed_for_the_device(detector_set, tmp_path, capsys, monkeypatch):
    """scripts/device_round.py: the images at the highest JPEG quality that fits the budget beside
    what else travels, the labels as they are; a budget nothing fits, a set without images or a
    label, or a folder outside the repository, the repository itself, one git does not ignore or
    one that holds something else: a one-line error, exit status 2, nothing written. The device
    command's training arguments are train_detector.py's; without wheels it installs none."""
    import shlex
    import subprocess

    import cv2
    import device_round
    from device_round import QUALITIES, device_command, encode_images, main, pack
    from train_detector import parser

    data, repo = detector_set[0], tmp_path / "repo"
    subprocess.run(["git", "init", "-q", str(repo)], check=True)  # a repository with only its .gitignore
    (repo / ".gitignore").write_text("/.round/\n.*.partial-*\n")  # as the repository's
    images = sorted((data / "images").rglob("*.jpg"))
    labels = sum(p.stat().st_size for p in (data / "labels").rglob("*.txt"))
    size = {q: sum(map(len, encode_images(images, q))) for q in QUALITIES}
    assert size[95] > size[85] > size[70]
    budget = (labels + 23 + (size[85] + size[80]) / 2) / 2**20  # 23: the .gitignore and an empty command.sh
    got = pack(data / "data.yaml", repo / ".round", budget, wheels=False, root=repo)
    assert got["quality"] == 80 and abs(got["travels_mib"] - (labels + 23 + size[80]) / 2**20) < 1e-9
    for name in ("s0_f00000", "s0_f00700"):
        grey = cv2.imread(str(repo / ".round" / "data" / "images" / "val" / f"{name}.jpg"), cv2.IMREAD_UNCHANGED)
        assert grey.shape == (480, 640)
        assert (repo / ".round" / "data" / "labels" / "val" / f"{name}.txt").read_text() == \
            (data / "labels" / "val" / f"{name}.txt").read_text()
    (tmp_path / "bad" / "images" / "train").mkdir(parents=True)
    (tmp_path / "bad" / "data.yaml").write_text((data / "data.yaml").read_text().replace(str(data.resolve()), str(tmp_path / "bad")))
    unlabelled = tmp_path / "unlabelled"
    subprocess.run(["cp", "-r", str(data), str(unlabelled)], check=True)
    (unlabelled / "data.yaml").write_text((data / "data.yaml").read_text().replace(str(data.resolve()), str(unlabelled)))
    (unlabelled / "labels" / "val" / "s0_f00700.txt").unlink()
    (repo / "tracked").mkdir()
    (repo / ".round" / "command.sh").unlink()  # the pack above (its command.sh, empty) no longer one
    monkeypatch.setattr(device_round, "ROOT", repo)
    yaml_ = str(data / "data.yaml")
    for argv, why in ((["--data", yaml_, "--out", str(repo / ".round" / "a"), "--budget-mib", "0.001"], "do not fit 0.001 MiB"),
                      (["--data", str(tmp_path / "bad" / "data.yaml"), "--out", str(repo / ".round" / "a")],
                       "no images in its train split"),
                      (["--data", str(unlabelled / "data.yaml"), "--out", str(repo / ".round" / "a")], "s0_f00700.txt: no label file"),
                      (["--data", yaml_, "--out", str(tmp_path / "out")], "not a folder inside the repository"),
                      (["--data", yaml_, "--out", str(repo)], "not a folder inside the repository"),
                      (["--data", yaml_, "--out", str(repo / "tracked")], "not ignored by git"),
                      (["--data", yaml_, "--out", str(repo / ".round")], "exists and is no earlier pack")):
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--no-wheels"])
        assert exc.value.code == 2 and why in capsys.readouterr().err
        assert not (repo / ".round" / "a").exists() and not (tmp_path / "out").exists()
    assert (repo / ".round" / "data" / "data.yaml").is_file() and (repo / "tracked").is_dir()  # nothing replaced
    command = device_command(".round", 0.12, ".round/start.pt")
    args = parser().parse_args(shlex.split(command.split("scripts/train_detector.py", 1)[1].split(" 2>&1 |", 1)[0]))
    assert (args.device, args.hours, args.start, args.no_row, args.cache_ram) == ("0", 0.12, ".round/start.pt", True, True)
    assert str(args.data) == ".round/data/data.yaml" and "--target /tmp/site .round/wheels/*.whl" in command
    assert command.startswith("set -o pipefail;") and "pip install" not in device_command(".round", 0.12, "shipped", wheels=False)
