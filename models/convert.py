"""Converts MediaPipe's face models (.tflite, from the mediapipe==0.10.21 wheel) to ONNX.

Run through models/convert.sh, which makes the pinned venv. Steps:
1. tf2onnx converts each .tflite. The attention landmark model holds 11 MediaPipe custom ops
   that onnxruntime cannot run; the handlers below rewrite each into standard ONNX ops, following
   mediapipe/util/tflite/operations/*.cc (version 2 of each op):
   - Landmarks2TransformMatrix: rotation from two landmarks, the rotated bounding box of a landmark
     subset, and the affine matrix mapping a 16x16 output grid into the 48x48 feature map
     (Gather, ReduceMin/ReduceMax, arithmetic).
   - TransformTensorBilinear: bilinear sampling of the feature map at those positions, zero where
     the position leaves the map (GridSample with align_corners=1, times an in-bounds mask).
   - TransformLandmarks: the affine matrix applied to 2-D landmarks (MatMul + Add).
2. Verification on real face crops: the ONNX models (onnxruntime) against the TFLite interpreter.
   TensorFlow's interpreter has no MediaPipe ops, so the attention model is cut at them: the
   TFLite graph runs with the custom ops' outputs as extra inputs, computed in numpy by a direct
   transcription of the C++ kernels, and their inputs as extra outputs.
"""

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import zipfile

import numpy as np

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import onnx  # noqa: E402
import onnxruntime as ort  # noqa: E402
import tensorflow as tf  # noqa: E402
import tf2onnx  # noqa: E402
from tensorflow.lite.python import schema_py_generated as tfl_schema  # noqa: E402
from tf2onnx import utils  # noqa: E402

DETECTOR = "mediapipe/modules/face_detection/face_detection_short_range.tflite"
LANDMARKER = "mediapipe/modules/face_landmark/face_landmark_with_attention.tflite"
OPSET = 17


# --- custom op handlers (tf2onnx graph API) ------------------------------------------------------


def _const(ctx, value, dtype=np.float32):
    return ctx.make_const(utils.make_name("const"), np.array(value, dtype=dtype)).output[0]


def _op(ctx, op_type, inputs, **attr):
    return ctx.make_node(op_type, inputs, attr=attr).output[0]


def _slice(ctx, x, starts, ends, axes):
    return _op(
        ctx,
        "Slice",
        [x, _const(ctx, starts, np.int64), _const(ctx, ends, np.int64), _const(ctx, axes, np.int64)],
    )


def _replace_with(ctx, node, result):
    """Turns the custom node into an Identity of `result`, keeping its output name and shape."""
    node.type = "Identity"
    node.domain = ""
    for name in list(node.attr.keys()):
        del node.attr[name]
    ctx.replace_inputs(node, [result])


def landmarks_to_transform_matrix(ctx, node, name, args):
    """Landmarks2TransformMatrix v2 (landmarks_to_transform_matrix.cc)."""
    subset = [int(i) for i in node.get_attr_value("subset_idxs")]
    left = int(node.get_attr_value("left_rotation_idx"))
    right = int(node.get_attr_value("right_rotation_idx"))
    target = float(node.get_attr_value("target_rotation_radians"))
    out_w = float(node.get_attr_value("output_width"))
    out_h = float(node.get_attr_value("output_height"))
    scale_x = float(node.get_attr_value("scale_x"))
    scale_y = float(node.get_attr_value("scale_y"))

    landmarks = node.input[0]  # [1, N, 3]
    xs = _slice(ctx, landmarks, [0], [1], [2])  # [1, N, 1]
    ys = _slice(ctx, landmarks, [1], [2], [2])

    def gather(values, idx):
        return _op(ctx, "Gather", [values, _const(ctx, idx, np.int64)], axis=1)

    # rotation = target - atan2(dy, dx); only its cosine and sine are needed.
    dx = _op(ctx, "Sub", [gather(xs, [right]), gather(xs, [left])])  # [1, 1, 1]
    dy = _op(ctx, "Sub", [gather(ys, [right]), gather(ys, [left])])
    norm = _op(ctx, "Sqrt", [_op(ctx, "Add", [_op(ctx, "Mul", [dx, dx]), _op(ctx, "Mul", [dy, dy])])])
    # atan2(0, 0) = 0 in the C++ kernel: cos 1, sin 0.
    degenerate = _op(ctx, "Equal", [norm, _const(ctx, 0.0)])
    cos_a = _op(ctx, "Where", [degenerate, _const(ctx, 1.0), _op(ctx, "Div", [dx, norm])])
    sin_a = _op(ctx, "Where", [degenerate, _const(ctx, 0.0), _op(ctx, "Div", [dy, norm])])
    ct, st = math.cos(target), math.sin(target)
    # cos(t - a) = cos t cos a + sin t sin a; sin(t - a) = sin t cos a - cos t sin a.
    c = _op(ctx, "Add", [_op(ctx, "Mul", [cos_a, _const(ctx, ct)]), _op(ctx, "Mul", [sin_a, _const(ctx, st)])])
    s = _op(ctx, "Sub", [_op(ctx, "Mul", [cos_a, _const(ctx, st)]), _op(ctx, "Mul", [sin_a, _const(ctx, ct)])])

    # Subset rotated by the rotation, its bounding box, the box centre rotated back.
    sub_x = gather(xs, subset)  # [1, K, 1]
    sub_y = gather(ys, subset)
    rot_x = _op(ctx, "Sub", [_op(ctx, "Mul", [c, sub_x]), _op(ctx, "Mul", [s, sub_y])])
    rot_y = _op(ctx, "Add", [_op(ctx, "Mul", [s, sub_x]), _op(ctx, "Mul", [c, sub_y])])
    min_x = _op(ctx, "ReduceMin", [rot_x], axes=[1], keepdims=1)
    max_x = _op(ctx, "ReduceMax", [rot_x], axes=[1], keepdims=1)
    min_y = _op(ctx, "ReduceMin", [rot_y], axes=[1], keepdims=1)
    max_y = _op(ctx, "ReduceMax", [rot_y], axes=[1], keepdims=1)
    half = _const(ctx, 0.5)
    mid_x = _op(ctx, "Mul", [_op(ctx, "Add", [min_x, max_x]), half])
    mid_y = _op(ctx, "Mul", [_op(ctx, "Add", [min_y, max_y]), half])
    crop_x = _op(ctx, "Add", [_op(ctx, "Mul", [c, mid_x]), _op(ctx, "Mul", [s, mid_y])])
    crop_y = _op(ctx, "Sub", [_op(ctx, "Mul", [c, mid_y]), _op(ctx, "Mul", [s, mid_x])])
    sx = _op(ctx, "Mul", [_op(ctx, "Sub", [max_x, min_x]), _const(ctx, scale_x / out_w)])
    sy = _op(ctx, "Mul", [_op(ctx, "Sub", [max_y, min_y]), _const(ctx, scale_y / out_h)])

    # shift(crop) * rotate(-rotation) * scale(sx, sy) * shift(-out/2).
    m00 = _op(ctx, "Mul", [c, sx])
    m01 = _op(ctx, "Mul", [s, sy])
    m10 = _op(ctx, "Neg", [_op(ctx, "Mul", [s, sx])])
    m11 = _op(ctx, "Mul", [c, sy])
    hw, hh = _const(ctx, -out_w / 2.0), _const(ctx, -out_h / 2.0)
    m03 = _op(ctx, "Add", [_op(ctx, "Add", [_op(ctx, "Mul", [m00, hw]), _op(ctx, "Mul", [m01, hh])]), crop_x])
    m13 = _op(ctx, "Add", [_op(ctx, "Add", [_op(ctx, "Mul", [m10, hw]), _op(ctx, "Mul", [m11, hh])]), crop_y])
    zero, one = _const(ctx, [[[0.0]]]), _const(ctx, [[[1.0]]])
    row = [m00, m01, zero, m03, m10, m11, zero, m13, zero, zero, one, zero, zero, zero, zero, one]
    flat = _op(ctx, "Concat", row, axis=2)  # [1, 1, 16]
    _replace_with(ctx, node, _op(ctx, "Reshape", [flat, _const(ctx, [1, 4, 4], np.int64)]))


def transform_tensor_bilinear(ctx, node, name, args):
    """TransformTensorBilinear v2 (transform_tensor_bilinear.cc)."""
    out_w = int(node.get_attr_value("output_width"))
    out_h = int(node.get_attr_value("output_height"))
    features, matrix = node.input[0], node.input[1]  # [1, H, W, C] NHWC, [1, 4, 4]
    _, in_h, in_w, _ = ctx.get_shape(features)
    assert in_h > 1 and in_w > 1, f"{node.name}: static feature shape needed"

    def element(r, col):
        return _slice(ctx, matrix, [r, col], [r + 1, col + 1], [1, 2])  # [1, 1, 1]

    m00, m01, m03 = element(0, 0), element(0, 1), element(0, 3)
    m10, m11, m13 = element(1, 0), element(1, 1), element(1, 3)
    # Align-corners correction: T -> S * T * A (pixel centres at +0.5).
    half = _const(ctx, 0.5)

    def corrected(a, b, t):
        return _op(ctx, "Sub", [_op(ctx, "Add", [t, _op(ctx, "Mul", [_op(ctx, "Add", [a, b]), half])]), half])

    m03c, m13c = corrected(m00, m01, m03), corrected(m10, m11, m13)
    # [1, 3, 2]: columns give x and y of (out_x, out_y, 1) @ A.
    a_mat = _op(
        ctx,
        "Reshape",
        [_op(ctx, "Concat", [m00, m10, m01, m11, m03c, m13c], axis=2), _const(ctx, [1, 3, 2], np.int64)],
    )
    grid = np.array([[x, y, 1.0] for y in range(out_h) for x in range(out_w)], dtype=np.float32)
    coords = _op(ctx, "MatMul", [_const(ctx, grid), a_mat])  # [1, out_h*out_w, 2] input pixels
    tc_x = _slice(ctx, coords, [0], [1], [2])
    tc_y = _slice(ctx, coords, [1], [2], [2])
    zero = _const(ctx, 0.0)

    def inside(v, limit):
        return _op(ctx, "And", [_op(ctx, "GreaterOrEqual", [v, zero]), _op(ctx, "LessOrEqual", [v, _const(ctx, limit)])])

    mask = _op(ctx, "Cast", [_op(ctx, "And", [inside(tc_x, in_w - 1.0), inside(tc_y, in_h - 1.0)])], to=onnx.TensorProto.FLOAT)
    mask = _op(ctx, "Reshape", [mask, _const(ctx, [1, 1, out_h, out_w], np.int64)])
    # Pixels to GridSample's [-1, 1] (align_corners=1: -1 and 1 are the centres of the edge pixels).
    norm = _op(
        ctx,
        "Sub",
        [_op(ctx, "Mul", [coords, _const(ctx, [2.0 / (in_w - 1.0), 2.0 / (in_h - 1.0)])]), _const(ctx, 1.0)],
    )
    norm = _op(ctx, "Reshape", [norm, _const(ctx, [1, out_h, out_w, 2], np.int64)])
    nchw = _op(ctx, "Transpose", [features], perm=[0, 3, 1, 2])
    sampled = _op(ctx, "GridSample", [nchw, norm], align_corners=1, mode="bilinear", padding_mode="zeros")
    masked = _op(ctx, "Mul", [sampled, mask])
    _replace_with(ctx, node, _op(ctx, "Transpose", [masked], perm=[0, 2, 3, 1]))


def transform_landmarks(ctx, node, name, args):
    """TransformLandmarks v2 (transform_landmarks.cc), 2-D landmarks."""
    landmarks, matrix = node.input[0], node.input[1]  # [1, N, 2], [1, 4, 4]
    dims = ctx.get_shape(landmarks)[-1]
    assert dims == 2, f"{node.name}: {dims}-D landmarks are not used by this model"
    linear = _op(ctx, "Transpose", [_slice(ctx, matrix, [0, 0], [2, 2], [1, 2])], perm=[0, 2, 1])
    shift = _op(ctx, "Transpose", [_slice(ctx, matrix, [0, 3], [2, 4], [1, 2])], perm=[0, 2, 1])
    _replace_with(ctx, node, _op(ctx, "Add", [_op(ctx, "MatMul", [landmarks, linear]), shift]))


CUSTOM_OP_HANDLERS = {
    "TFL_Landmarks2TransformMatrix": (landmarks_to_transform_matrix, []),
    "TFL_TransformTensorBilinear": (transform_tensor_bilinear, []),
    "TFL_TransformLandmarks": (transform_landmarks, []),
}


def canonicalize(model):
    """Renames and orders the graph by structure alone, so the file is byte-reproducible.

    tf2onnx's node order and generated names vary from run to run; here every tensor gets a
    content hash (op, attributes and input hashes, like a Merkle tree), nodes are sorted
    topologically with that hash breaking ties, and names follow the resulting order.
    """
    graph = model.graph
    kept_names = {i.name for i in graph.input} | {o.name for o in graph.output}
    digest = {i.name: hashlib.sha256(b"input:" + i.name.encode()).hexdigest() for i in graph.input}
    for init in graph.initializer:
        unnamed = onnx.TensorProto()
        unnamed.CopyFrom(init)
        unnamed.name = ""
        digest[init.name] = hashlib.sha256(b"init:" + unnamed.SerializeToString()).hexdigest()
    nodes = list(graph.node)
    node_digest = {}
    pending = list(range(len(nodes)))
    while pending:
        progressed = []
        for k in pending:
            n = nodes[k]
            if all(i == "" or i in digest for i in n.input):
                h = hashlib.sha256()
                h.update(f"{n.domain}:{n.op_type}".encode())
                for a in sorted(n.attribute, key=lambda a: a.name):
                    h.update(a.SerializeToString())
                for i in n.input:
                    h.update(digest.get(i, "").encode())
                node_digest[k] = h.hexdigest()
                for j, o in enumerate(n.output):
                    digest[o] = hashlib.sha256(f"{node_digest[k]}:{j}".encode()).hexdigest()
                progressed.append(k)
        assert progressed, "graph has a cycle or a dangling input"
        finished = set(progressed)
        pending = [k for k in pending if k not in finished]
    # Kahn's algorithm, smallest hash first.
    producers = {o: k for k, n in enumerate(nodes) for o in n.output}
    deps = {k: {producers[i] for i in n.input if i in producers} for k, n in enumerate(nodes)}
    order, done = [], set()
    while len(order) < len(nodes):
        ready = [k for k in range(len(nodes)) if k not in done and deps[k] <= done]
        k = min(ready, key=lambda k: node_digest[k])
        order.append(k)
        done.add(k)
    rename = {}
    init_by_name = {i.name: i for i in graph.initializer}
    init_order = []
    for pos, k in enumerate(order):
        n = nodes[k]
        for i in n.input:
            if i in init_by_name and i not in rename:
                rename[i] = f"c{len(init_order)}"
                init_order.append(init_by_name[i])
        for j, o in enumerate(n.output):
            if o not in kept_names:
                rename[o] = f"t{pos}" if len(n.output) == 1 else f"t{pos}_{j}"
    new_nodes = []
    for pos, k in enumerate(order):
        n = onnx.NodeProto()
        n.CopyFrom(nodes[k])
        n.name = f"{n.op_type}_{pos}"
        n.input[:] = [rename.get(i, i) for i in n.input]
        n.output[:] = [rename.get(o, o) for o in n.output]
        new_nodes.append(n)
    new_inits = []
    for init in init_order:
        c = onnx.TensorProto()
        c.CopyFrom(init)
        c.name = rename[init.name]
        new_inits.append(c)
    del graph.node[:]
    graph.node.extend(new_nodes)
    del graph.initializer[:]
    graph.initializer.extend(new_inits)
    del graph.value_info[:]


def convert(tflite_path, onnx_path):
    # NHWC input, as MediaPipe feeds it (an NCHW export saved 8 % with ONNX Runtime's CPU
    # provider and nothing with OpenVINO, kamen-mesh's default; see the README).
    model, _ = tf2onnx.convert.from_tflite(tflite_path, opset=OPSET, custom_op_handlers=CUSTOM_OP_HANDLERS)
    leftover = sorted({n.op_type for n in model.graph.node if n.domain not in ("", "ai.onnx")})
    assert not leftover, f"non-standard ops left in {onnx_path}: {leftover}"
    canonicalize(model)
    # Provenance in the file itself; no timestamps, so the output is reproducible.
    model.producer_name = "kamen models/convert.py"
    model.doc_string = f"Converted from {os.path.basename(tflite_path)} (mediapipe==0.10.21) by tf2onnx {tf2onnx.__version__}"
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, onnx_path)


# --- numpy transcriptions of the C++ kernels (for verification only) -----------------------------


def ref_landmarks_to_transform_matrix(landmarks, attrs):
    lm = landmarks.reshape(-1, 3).astype(np.float32)
    li, ri = attrs["left_rotation_idx"], attrs["right_rotation_idx"]
    rot = np.float32(attrs["target_rotation_radians"]) - np.float32(
        math.atan2(lm[ri, 1] - lm[li, 1], lm[ri, 0] - lm[li, 0])
    )
    c, s = np.float32(math.cos(rot)), np.float32(math.sin(rot))
    pts = lm[attrs["subset_idxs"], :2]
    rx = c * pts[:, 0] - s * pts[:, 1]
    ry = s * pts[:, 0] + c * pts[:, 1]
    w, h = rx.max() - rx.min(), ry.max() - ry.min()
    mx, my = (rx.max() + rx.min()) / 2, (ry.max() + ry.min()) / 2
    ci, si = np.float32(math.cos(-rot)), np.float32(math.sin(-rot))
    crop_x, crop_y = ci * mx - si * my, si * mx + ci * my

    def mat(*v):
        return np.array(v, dtype=np.float64).reshape(4, 4)

    t = mat(1, 0, 0, crop_x, 0, 1, 0, crop_y, 0, 0, 1, 0, 0, 0, 0, 1)
    r = -rot
    t = t @ mat(math.cos(r), -math.sin(r), 0, 0, math.sin(r), math.cos(r), 0, 0, 0, 0, 1, 0, 0, 0, 0, 1)
    sx = attrs["scale_x"] * w / attrs["output_width"]
    sy = attrs["scale_y"] * h / attrs["output_height"]
    t = t @ mat(sx, 0, 0, 0, 0, sy, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1)
    t = t @ mat(1, 0, 0, -attrs["output_width"] / 2, 0, 1, 0, -attrs["output_height"] / 2, 0, 0, 1, 0, 0, 0, 0, 1)
    return t.astype(np.float32).reshape(1, 4, 4)


def ref_transform_tensor_bilinear(features, matrix, attrs):
    _, in_h, in_w, ch = features.shape
    out_h, out_w = attrs["output_height"], attrs["output_width"]
    m = matrix.reshape(16).astype(np.float32)
    xt, yt = m[0:4].copy(), m[4:8].copy()
    xt[3] += xt[0] * 0.5 + xt[1] * 0.5 - 0.5
    yt[3] += yt[0] * 0.5 + yt[1] * 0.5 - 0.5
    out = np.zeros((1, out_h, out_w, ch), dtype=np.float32)
    src = features[0]

    def read(y, x):
        if y < 0 or x < 0 or y >= in_h or x >= in_w:
            return np.zeros(ch, dtype=np.float32)
        return src[y, x]

    for oy in range(out_h):
        for ox in range(out_w):
            tx = xt[0] * ox + xt[1] * oy + xt[3]
            ty = yt[0] * ox + yt[1] * oy + yt[3]
            if tx < 0 or tx > in_w - 1 or ty < 0 or ty > in_h - 1:
                continue
            fx, fy = math.floor(tx), math.floor(ty)
            rc, lc = tx - fx, ty - fy
            upper = (1 - rc) * read(fy, fx) + rc * read(fy, fx + 1)
            lower = (1 - rc) * read(fy + 1, fx) + rc * read(fy + 1, fx + 1)
            out[0, oy, ox] = lc * lower + (1 - lc) * upper
    return out


def ref_transform_landmarks(landmarks, matrix):
    m = matrix.reshape(16)
    lm = landmarks.reshape(-1, 2)
    x = m[0] * lm[:, 0] + m[1] * lm[:, 1] + m[3]
    y = m[4] * lm[:, 0] + m[5] * lm[:, 1] + m[7]
    return np.stack([x, y], axis=1).reshape(landmarks.shape).astype(np.float32)


class CutTflite:
    """The attention model in TFLite's interpreter with its custom ops computed in numpy."""

    def __init__(self, path, workdir):
        with open(path, "rb") as f:
            buf = f.read()
        model = tfl_schema.ModelT.InitFromObj(tfl_schema.Model.GetRootAsModel(buf, 0))
        graph = model.subgraphs[0]
        names = [t.name.decode() for t in graph.tensors]
        self.custom = []  # (kind, input names, output name, attrs) in graph order
        kept = []
        for op in graph.operators:
            code = model.operatorCodes[op.opcodeIndex]
            if code.customCode:
                kind = code.customCode.decode()
                options = op.customOptions
                attrs = {} if options is None else _flex_attrs(np.asarray(options, np.uint8).tobytes())
                self.custom.append((kind, [names[i] for i in op.inputs], names[op.outputs[0]], attrs))
                graph.inputs = list(graph.inputs) + [op.outputs[0]]
                graph.outputs = list(graph.outputs) + [i for i in op.inputs if i not in graph.outputs]
            else:
                kept.append(op)
        graph.operators = kept
        builder = __import__("flatbuffers").Builder(1024)
        builder.Finish(model.Pack(builder), file_identifier=b"TFL3")
        cut_path = os.path.join(workdir, "cut.tflite")
        with open(cut_path, "wb") as f:
            f.write(builder.Output())
        self.interpreter = tf.lite.Interpreter(model_path=cut_path)
        self.interpreter.allocate_tensors()
        self.inputs = {d["name"]: d for d in self.interpreter.get_input_details()}
        self.outputs = {d["name"]: d for d in self.interpreter.get_output_details()}

    def run(self, image):
        known = {}
        # Each pass fixes the custom ops whose inputs the previous pass produced; three suffice
        # (matrix, then sampling, then landmarks), a fourth confirms the fixed point.
        for _ in range(4):
            for name, det in self.inputs.items():
                if name == "input_1":
                    self.interpreter.set_tensor(det["index"], image)
                else:
                    self.interpreter.set_tensor(det["index"], known.get(name, np.zeros(det["shape"], np.float32)))
            self.interpreter.invoke()
            values = {n: self.interpreter.get_tensor(d["index"]) for n, d in self.outputs.items()}
            for kind, ins, out, attrs in self.custom:
                args = [values.get(i, known.get(i)) for i in ins]
                if kind == "Landmarks2TransformMatrix":
                    known[out] = ref_landmarks_to_transform_matrix(args[0], attrs)
                elif kind == "TransformTensorBilinear":
                    known[out] = ref_transform_tensor_bilinear(args[0], args[1], attrs)
                elif kind == "TransformLandmarks":
                    known[out] = ref_transform_landmarks(args[0], args[1])
                else:
                    raise ValueError(kind)
        return values


def _flex_attrs(data):
    from flatbuffers import flexbuffers

    root = flexbuffers.Loads(data)
    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in root.items()}


# --- verification on real faces ------------------------------------------------------------------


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


def verify(out_dir, tflite_dir, image_paths, workdir):
    det_tfl = tf.lite.Interpreter(model_path=os.path.join(tflite_dir, DETECTOR))
    det_tfl.allocate_tensors()
    det_onnx = ort.InferenceSession(os.path.join(out_dir, "face_detection_short_range.onnx"), providers=["CPUExecutionProvider"])
    lm_onnx = ort.InferenceSession(os.path.join(out_dir, "face_landmark_with_attention.onnx"), providers=["CPUExecutionProvider"])
    lm_tfl = CutTflite(os.path.join(tflite_dir, LANDMARKER), workdir)
    out_names = [o.name for o in lm_onnx.get_outputs()]
    report = {"images": 0, "detector_max_rel": 0.0, "landmarks_max_abs_px": 0.0, "faceflag_max_abs": 0.0}
    for label, image in load_images(image_paths):
        tensor, side = detector_input(image)
        det_tfl.set_tensor(det_tfl.get_input_details()[0]["index"], tensor)
        det_tfl.invoke()
        tfl_out = {d["name"]: det_tfl.get_tensor(d["index"]) for d in det_tfl.get_output_details()}
        onnx_out = dict(zip([o.name for o in det_onnx.get_outputs()], det_onnx.run(None, {det_onnx.get_inputs()[0].name: tensor})))
        for name, value in tfl_out.items():
            # Relative to the output's magnitude: box offsets are in 128-pixel units.
            rel = max_abs(value, onnx_out[name]) / max(1.0, float(np.max(np.abs(value))))
            report["detector_max_rel"] = max(report["detector_max_rel"], rel)
        # A face crop from the best anchor's box (anchors of the 16x16 and 8x8 grids).
        scores = tfl_out["classificators"].reshape(-1)
        best = int(np.argmax(scores))
        anchors = [((x + 0.5) / 16, (y + 0.5) / 16) for y in range(16) for x in range(16) for _ in range(2)]
        anchors += [((x + 0.5) / 8, (y + 0.5) / 8) for y in range(8) for x in range(8) for _ in range(6)]
        box = tfl_out["regressors"].reshape(-1, 16)[best]
        cx = (box[0] / 128 + anchors[best][0]) * side
        cy = (box[1] / 128 + anchors[best][1]) * side
        size = max(box[2], box[3]) / 128 * side * 1.5
        crop = (bilinear_crop(image, cx, cy, size, 192) / 255.0)[None].astype(np.float32)
        want = lm_tfl.run(crop)
        got = dict(zip(out_names, lm_onnx.run(None, {"input_1": crop})))
        for name in out_names:
            diff = max_abs(want[name], got[name])
            key = "faceflag_max_abs" if name == "conv_faceflag" else "landmarks_max_abs_px"
            report[key] = max(report[key], diff)
        report["images"] += 1
        print(f"  {label}: face score {1 / (1 + math.exp(-float(got['conv_faceflag'].reshape(-1)[0]))):.3f}", flush=True)
    return report


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", required=True, help="the mediapipe==0.10.21 wheel")
    parser.add_argument("--out", required=True, help="output folder (models/)")
    parser.add_argument("--workdir", required=True, help="scratch folder")
    parser.add_argument("--verify", nargs="*", default=[], help="photos and videos with faces")
    args = parser.parse_args()

    with zipfile.ZipFile(args.wheel) as wheel:
        for member in (DETECTOR, LANDMARKER):
            wheel.extract(member, args.workdir)
    outputs = {
        "face_detection_short_range.onnx": DETECTOR,
        "face_landmark_with_attention.onnx": LANDMARKER,
    }
    for onnx_name, member in outputs.items():
        print(f"converting {member}", flush=True)
        convert(os.path.join(args.workdir, member), os.path.join(args.out, onnx_name))

    manifest = {"wheel": os.path.basename(args.wheel), "wheel_sha256": _sha256(args.wheel), "files": {}}
    for onnx_name, member in outputs.items():
        manifest["files"][onnx_name] = {
            "sha256": _sha256(os.path.join(args.out, onnx_name)),
            "source": member,
            "source_sha256": _sha256(os.path.join(args.workdir, member)),
        }
    manifest["tools"] = {
        "tensorflow": tf.__version__,
        "tf2onnx": tf2onnx.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": ort.__version__,
        "opset": OPSET,
    }
    if args.verify:
        print("verifying against the TFLite interpreter", flush=True)
        report = verify(args.out, args.workdir, args.verify, args.workdir)
        print(json.dumps(report), flush=True)
        assert report["images"] > 0, "no verification images"
        # Landmarks are in 192-pixel crop units; 1e-3 px is far below the parity floor.
        assert report["landmarks_max_abs_px"] < 1e-3, report
        assert report["faceflag_max_abs"] < 1e-3, report
        assert report["detector_max_rel"] < 1e-4, report
        manifest["verification"] = report
    print(json.dumps(manifest, indent=2))


def _sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


if __name__ == "__main__":
    sys.exit(main())
