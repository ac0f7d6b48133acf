"""Verification of the converted models on real faces: ONNX Runtime against the TFLite interpreter.

Face crops come from the photos and frames of the GRID clips: the detector's best box, grown and
resampled (axis-aligned, edges replicated). The attention model runs in TFLite cut at its custom
ops (attention_ops.CutTflite); the Face Landmarker's models have none. The end-to-end check
against MediaPipe itself is the parity tests (crates/mesh/tests/).
"""

import math
import os
import subprocess

import numpy as np
import onnxruntime as ort
import tensorflow as tf

from attention_ops import CutTflite

# MediaPipe's kLandmarksSubsetIdxs (face_blendshapes_graph.cc): the 146 landmarks the blendshape
# model reads, as crates/mesh/src/blendshapes.rs feeds them.
BLENDSHAPE_SUBSET = [
    0, 1, 4, 5, 6, 7, 8, 10, 13, 14, 17, 21, 33, 37, 39, 40, 46, 52, 53, 54, 55, 58, 61, 63, 65,
    66, 67, 70, 78, 80, 81, 82, 84, 87, 88, 91, 93, 95, 103, 105, 107, 109, 127, 132, 133, 136,
    144, 145, 146, 148, 149, 150, 152, 153, 154, 155, 157, 158, 159, 160, 161, 162, 163, 168, 172,
    173, 176, 178, 181, 185, 191, 195, 197, 234, 246, 249, 251, 263, 267, 269, 270, 276, 282, 283,
    284, 285, 288, 291, 293, 295, 296, 297, 300, 308, 310, 311, 312, 314, 317, 318, 321, 323, 324,
    332, 334, 336, 338, 356, 361, 362, 365, 373, 374, 375, 377, 378, 379, 380, 381, 382, 384, 385,
    386, 387, 388, 389, 390, 397, 398, 400, 402, 405, 409, 415, 454, 466, 468, 469, 470, 471, 472,
    473, 474, 475, 476, 477,
]


def load_images(paths):
    """Photos (via ffmpeg, any format) and video frames (every 25th frame), as HxWx3 uint8."""
    images = []
    for path in paths:
        probe = subprocess.run(
            ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height", "-of", "csv=p=0", path],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        w, h = (int(v) for v in probe.split(","))
        raw = subprocess.run(
            ["ffmpeg", "-v", "error", "-i", path, "-an", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
            check=True,
            capture_output=True,
        ).stdout
        frames = np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3)
        images.extend((f"{os.path.basename(path)}#{i}", frames[i]) for i in range(0, len(frames), 25))
    return images


def bilinear_crop(image, cx, cy, size, out):
    """An axis-aligned square crop resampled to out x out, edge pixels replicated."""
    h, w, _ = image.shape
    coords = (np.arange(out) + 0.5) / out * size - size / 2
    xs = np.clip(cx + coords, 0, w - 1)
    ys = np.clip(cy + coords, 0, h - 1)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (xs - x0)[None, :, None], (ys - y0)[:, None, None]
    img = image.astype(np.float32)
    top = img[y0][:, x0] * (1 - fx) + img[y0][:, x1] * fx
    bottom = img[y1][:, x0] * (1 - fx) + img[y1][:, x1] * fx
    return top * (1 - fy) + bottom * fy


def detector_input(image):
    """Letterboxed 128x128 in [-1, 1] (like MediaPipe's detector input, sampling aside)."""
    h, w, _ = image.shape
    side = max(w, h)
    crop = bilinear_crop(np.pad(image, ((0, side - h), (0, side - w), (0, 0))), side / 2, side / 2, side, 128)
    return (crop / 127.5 - 1.0)[None].astype(np.float32), side


def max_abs(a, b):
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


class FaceBoxes:
    """The detector in TFLite and ONNX Runtime on each image: their largest output difference
    and, from TFLite's best anchor, a square face box (centre and side in pixels, grown 1.5x)."""

    def __init__(self, tflite_path, onnx_path):
        self.tfl = tf.lite.Interpreter(model_path=tflite_path)
        self.tfl.allocate_tensors()
        self.onnx = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
        self.max_rel = 0.0
        # Anchor centres of the 16x16 and 8x8 grids, in MediaPipe's order.
        self.anchors = [((x + 0.5) / 16, (y + 0.5) / 16) for y in range(16) for x in range(16) for _ in range(2)]
        self.anchors += [((x + 0.5) / 8, (y + 0.5) / 8) for y in range(8) for x in range(8) for _ in range(6)]

    def box(self, image):
        tensor, side = detector_input(image)
        self.tfl.set_tensor(self.tfl.get_input_details()[0]["index"], tensor)
        self.tfl.invoke()
        tfl_out = {d["name"]: self.tfl.get_tensor(d["index"]) for d in self.tfl.get_output_details()}
        names = [o.name for o in self.onnx.get_outputs()]
        onnx_out = dict(zip(names, self.onnx.run(None, {self.onnx.get_inputs()[0].name: tensor})))
        for name, value in tfl_out.items():
            # Relative to the output's magnitude: box offsets are in 128-pixel units.
            rel = max_abs(value, onnx_out[name]) / max(1.0, float(np.max(np.abs(value))))
            self.max_rel = max(self.max_rel, rel)
        best = int(np.argmax(tfl_out["classificators"].reshape(-1)))
        box = tfl_out["regressors"].reshape(-1, 16)[best]
        cx = (box[0] / 128 + self.anchors[best][0]) * side
        cy = (box[1] / 128 + self.anchors[best][1]) * side
        return cx, cy, max(box[2], box[3]) / 128 * side * 1.5


def verify_facemesh(detector, attention_tflite, attention_onnx, images, workdir):
    """The attention landmark model (cut at its custom ops in TFLite) on 192x192 face crops."""
    boxes = FaceBoxes(*detector)
    lm_onnx = ort.InferenceSession(attention_onnx, providers=["CPUExecutionProvider"])
    lm_tfl = CutTflite(attention_tflite, workdir)
    out_names = [o.name for o in lm_onnx.get_outputs()]
    report = {"images": 0, "landmarks_max_abs_px": 0.0, "faceflag_max_abs": 0.0}
    for label, image in images:
        crop = (bilinear_crop(image, *boxes.box(image), 192) / 255.0)[None].astype(np.float32)
        want = lm_tfl.run(crop)
        got = dict(zip(out_names, lm_onnx.run(None, {"input_1": crop})))
        for name in out_names:
            diff = max_abs(want[name], got[name])
            key = "faceflag_max_abs" if name == "conv_faceflag" else "landmarks_max_abs_px"
            report[key] = max(report[key], diff)
        report["images"] += 1
        print(f"  {label}: face score {1 / (1 + math.exp(-float(got['conv_faceflag'].reshape(-1)[0]))):.3f}", flush=True)
    report["detector_max_rel"] = boxes.max_rel
    return report


def _run_tflite(interpreter, value):
    interpreter.set_tensor(interpreter.get_input_details()[0]["index"], value)
    interpreter.invoke()
    return [interpreter.get_tensor(d["index"]) for d in interpreter.get_output_details()]


def verify_landmarker(detector, landmarks_model, blendshapes_model, images):
    """The Face Landmarker's landmark model on 256x256 face crops and its blendshape model on the
    146-landmark subset of those landmarks (crop pixels, as MediaPipe feeds image pixels).

    `landmarks_model` and `blendshapes_model` are (tflite path, onnx path) pairs."""
    boxes = FaceBoxes(*detector)
    lm_tfl = tf.lite.Interpreter(model_path=landmarks_model[0])
    lm_tfl.allocate_tensors()
    lm_onnx = ort.InferenceSession(landmarks_model[1], providers=["CPUExecutionProvider"])
    bs_tfl = tf.lite.Interpreter(model_path=blendshapes_model[0])
    bs_tfl.allocate_tensors()
    bs_onnx = ort.InferenceSession(blendshapes_model[1], providers=["CPUExecutionProvider"])
    report = {"images": 0, "landmarks_max_abs_px": 0.0, "presence_max_abs": 0.0, "tongue_max_abs": 0.0, "blendshapes_max_abs": 0.0}
    for label, image in images:
        crop = (bilinear_crop(image, *boxes.box(image), 256) / 255.0)[None].astype(np.float32)
        want = _run_tflite(lm_tfl, crop)  # landmarks, presence logit, tongue score
        got = lm_onnx.run(None, {"image": crop})
        for key, a, b in zip(("landmarks_max_abs_px", "presence_max_abs", "tongue_max_abs"), want, got):
            report[key] = max(report[key], max_abs(a, b))
        points = want[0].reshape(-1, 3)[BLENDSHAPE_SUBSET, :2][None].astype(np.float32)
        scores_want = _run_tflite(bs_tfl, points)[0]
        scores_got = bs_onnx.run(None, {"points": points})[0]
        report["blendshapes_max_abs"] = max(report["blendshapes_max_abs"], max_abs(scores_want, scores_got))
        report["images"] += 1
        presence = 1 / (1 + math.exp(-float(got[1].reshape(-1)[0])))
        print(f"  {label}: presence {presence:.3f}, jawOpen {float(scores_got.reshape(-1)[25]):.3f}", flush=True)
    report["detector_max_rel"] = boxes.max_rel
    return report
