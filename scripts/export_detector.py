"""Export the shipped detector weights to ONNX for ONNX Runtime on the CPU:

    .venv/bin/python scripts/export_detector.py [--weights PATH] [--imgsz 768] [--int8]

writes ``NAME.onnx`` beside the weights (input: one 3-channel image, the camera's frame
resized to ``imgsz`` pixels wide, ``detector.yolo_imgsz``, of any height: the detector runs
it on the rows below the sky, ``detector.yolo_skip_sky``) and ``NAME.onnx.json`` with the
SHA-256 of the weights it came from and the input width, which ``mlla_graph.detect.yolo``
checks before it uses the model. ``--int8`` also writes its
8-bit copy ``NAME.int8.onnx`` (and ``NAME.int8.onnx.json``): ONNX Runtime's static
quantization (QDQ, weights per channel), its activation ranges calibrated on rendered
frames of traverses the detector is never validated on (``INT8_SEEDS``), the detection head
left in float (with its convolutions in 8 bits too, 72 % of the boxes kept their float
box at IoU >= 0.9 against 84 %, and the model ran slower: docs/detector.md).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from mlla_graph.config import Config
from mlla_graph.detect.yolo import IMGSZ, WEIGHTS, inference_hw, model_input, offline_ultralytics, sha256_of
from mlla_graph.geometry import quat_to_matrix
from mlla_graph.sim.render import RenderedFrame, Renderer
from mlla_graph.sim.scenario import Simulation, simulate

INT8_SEEDS = (1001, 1002, 1003)  # training seeds of scripts/detector_data.py, rendered under the paper's sun
INT8_FRAMES = 30  # frames of each, spread over its traverse


def rendered_frames(sim: Simulation, n: int) -> list[RenderedFrame]:
    """``n`` frames of the simulated traverse, evenly spread, rendered at the true poses."""
    ds, gt = sim.dataset, sim.dataset.groundtruth
    renderer = Renderer(sim.scene, ds.camera, Config().render, np.random.default_rng(0))
    picks = np.linspace(0, len(gt.t_s) - 1, n).astype(int)
    return [renderer.render(quat_to_matrix(gt.q_BtoG[k]), gt.p_BinG_m[k], np.random.default_rng(int(k))) for k in picks]


def int8_images() -> list[np.ndarray]:
    """The frames ``quantize`` calibrates on: INT8_FRAMES of each of INT8_SEEDS."""
    return [f.image for seed in INT8_SEEDS for f in rendered_frames(simulate(Config(), seed), INT8_FRAMES)]


def quantize(onnx: Path, images: list[np.ndarray]) -> Path:
    """The 8-bit copy of the exported ``onnx`` (module doc), its activation ranges from the
    grey ``images`` as the detector feeds them, and its stamp (the float model's)."""
    import onnx as onnx_lib
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    model = onnx_lib.load(str(onnx))
    name, width = model.graph.input[0].name, json.loads(onnx.with_suffix(".onnx.json").read_text())["width_px"]
    head = next(n for n in model.graph.node if model.graph.output[0].name in n.output).name.rsplit("/", 1)[0] + "/"
    keep_float = [n.name for n in model.graph.node if n.name.startswith(head)]  # the detection head (module doc)

    class Frames(CalibrationDataReader):
        def __init__(self) -> None:
            self.left = iter(images)

        def get_next(self) -> dict[str, np.ndarray] | None:
            image = next(self.left, None)
            if image is None:
                return None
            x = model_input(image, width)[0].astype(np.float32) / np.float32(255.0)  # whole frames: a crop's rows too
            return {name: np.ascontiguousarray(np.broadcast_to(x, (1, 3, *x.shape)))}

    work = Path(tempfile.mkdtemp(prefix="mlla_int8_"))
    quant_pre_process(str(onnx), str(work / "pre.onnx"), skip_symbolic_shape=True)
    out = onnx.with_suffix(".int8.onnx")
    out.with_suffix(".onnx.json").unlink(missing_ok=True)  # no stamp beside a model being written
    # Weights in 7 bits (reduce_range): ONNX Runtime's u8s8 kernels on x86 CPUs without VNNI (AVX2, AVX-512F)
    # saturate their 16-bit sums; with full-range weights the model kept 0.62 of the float boxes on an AVX2 AMD EPYC
    # against 0.97 on a VNNI Xeon (docs/detector.md).
    quantize_static(str(work / "pre.onnx"), str(out), Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
                    reduce_range=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    nodes_to_exclude=keep_float)
    shutil.copyfile(onnx.with_suffix(".onnx.json"), out.with_suffix(".onnx.json"))
    shutil.rmtree(work, ignore_errors=True)
    return out


def export(weights: Path, imgsz: int = IMGSZ) -> Path:
    """The ONNX model of ``weights`` for frames resized to ``imgsz`` pixels wide (any height)
    and its stamp, beside them (module doc)."""
    cam = Config().camera
    hw = inference_hw(cam.width_px, cam.height_px, imgsz)
    work = Path(tempfile.mkdtemp(prefix="mlla_onnx_"))
    offline_ultralytics(work / "ultralytics")
    from ultralytics import YOLO

    shutil.copyfile(weights, work / weights.name)  # ultralytics writes the export beside its input
    made = Path(YOLO(str(work / weights.name)).export(format="onnx", imgsz=hw, dynamic=True, simplify=True, device="cpu"))
    out = weights.with_suffix(".onnx")
    weights.with_suffix(".onnx.json").unlink(missing_ok=True)  # no stamp beside a model being written
    shutil.copyfile(made, out)
    weights.with_suffix(".onnx.json").write_text(json.dumps({"source_sha256": sha256_of(weights), "width_px": imgsz}) + "\n")
    shutil.rmtree(work, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--imgsz", type=int, default=IMGSZ, help="the inference width [px] (detector.yolo_imgsz)")
    ap.add_argument("--int8", action="store_true", help="also the 8-bit copy (module doc)")
    args = ap.parse_args(argv)
    onnx = export(args.weights, args.imgsz)
    print(onnx)
    if args.int8:
        print(quantize(onnx, int8_images()))


if __name__ == "__main__":
    main()
