#!/usr/bin/env python3
"""Where MediaPipe's Face Landmarker spends its time, model by model.

Times each .tflite model of face_landmarker.task alone in TensorFlow Lite's interpreter with its XNNPACK delegate on one
thread — the runtime MediaPipe's CPU inference uses — on real inputs: a face crop of a GRID
frame for the landmark models, the 146 landmark points the blendshape model reads, the
letterboxed frame for the detector. Prints one JSON line per model (median and mean ms over
`--runs` calls) beside its multiply-accumulate count, and the model's MAC rate.

Needs TensorFlow: run it with models/convert.sh's venv after one conversion,

    .deps/venv-convert/bin/python bench/tflite_models_speed.py

(kamen-mesh's own per-stage times come from bench/mesh_speed.rs.)
"""

import argparse
import json
import os
import sys
import time
import zipfile

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "models"))

from verify import BLENDSHAPE_SUBSET, bilinear_crop, detector_input, load_images  # noqa: E402


def macs(interpreter):
    """Multiply-accumulates of the convolutions and fully connected layers."""
    total = 0
    tensors = {d["index"]: d for d in interpreter.get_tensor_details()}
    for op in interpreter._get_ops_details():
        name = op["op_name"]
        if name in ("CONV_2D", "DEPTHWISE_CONV_2D", "FULLY_CONNECTED"):
            weights = tensors[op["inputs"][1]]["shape"]
            out = tensors[op["outputs"][0]]["shape"]
            per_output = int(np.prod(weights[1:])) if name != "DEPTHWISE_CONV_2D" else int(np.prod(weights[1:3]))
            total += int(np.prod(out)) * per_output
    return total


def time_model(label, content, value, runs):
    interpreter = tf.lite.Interpreter(model_content=content, num_threads=1)
    interpreter.allocate_tensors()
    detail = interpreter.get_input_details()[0]
    interpreter.set_tensor(detail["index"], value.astype(np.float32).reshape(detail["shape"]))
    for _ in range(10):
        interpreter.invoke()
    wall = []
    for _ in range(runs):
        t0 = time.perf_counter()
        interpreter.invoke()
        wall.append((time.perf_counter() - t0) * 1000.0)
    wall.sort()
    count = macs(interpreter)
    median = wall[len(wall) // 2]
    print(json.dumps({
        "model": label,
        "median_ms": round(median, 3),
        "mean_ms": round(sum(wall) / len(wall), 3),
        "mmacs": round(count / 1e6, 1),
        "gmacs_per_s": round(count / median / 1e6, 1),
    }), flush=True)
    return interpreter


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    media = os.environ.get("KAMEN_MEDIA_DIR", os.path.join(ROOT, "..", "shared", "media"))
    deps = os.environ.get("KAMEN_DEPS", os.path.join(ROOT, ".deps"))
    parser.add_argument("--task", default=os.environ.get("KAMEN_FACE_LANDMARKER_TASK", os.path.join(deps, "face_landmarker", "face_landmarker.task")))
    parser.add_argument("--clip", default=os.path.join(media, "video", "grid", "lbbc2a.mpg"))
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()

    with zipfile.ZipFile(args.task) as task:
        models = {name: task.read(name) for name in ("face_detector.tflite", "face_landmarks_detector.tflite", "face_blendshapes.tflite")}
    _, frame = load_images([args.clip])[0]
    tensor, _ = detector_input(frame)
    time_model("face_detector", models["face_detector.tflite"], tensor, args.runs)
    # The face's crop: the frame's centre region, as the tracked crop roughly is.
    h, w, _ = frame.shape
    crop = bilinear_crop(frame, w / 2, h * 0.6, h * 0.9, 256) / 255.0
    landmarks = time_model("face_landmarks_detector", models["face_landmarks_detector.tflite"], crop, args.runs)
    points = landmarks.get_tensor(landmarks.get_output_details()[0]["index"]).reshape(-1, 3)[BLENDSHAPE_SUBSET, :2]
    time_model("face_blendshapes", models["face_blendshapes.tflite"], points, args.runs)


if __name__ == "__main__":
    sys.exit(main())
