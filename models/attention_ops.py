"""MediaPipe's custom ops in the attention landmark model (face_landmark_with_attention.tflite).

tf2onnx leaves 11 MediaPipe custom ops in that model which onnxruntime cannot run; the handlers
below rewrite each into standard ONNX ops, following mediapipe/util/tflite/operations/*.cc
(version 2 of each op):
- Landmarks2TransformMatrix: rotation from two landmarks, the rotated bounding box of a landmark
  subset, and the affine matrix mapping a 16x16 output grid into the 48x48 feature map
  (Gather, ReduceMin/ReduceMax, arithmetic).
- TransformTensorBilinear: bilinear sampling of the feature map at those positions, zero where
  the position leaves the map (GridSample with align_corners=1, times an in-bounds mask).
- TransformLandmarks: the affine matrix applied to 2-D landmarks (MatMul + Add).

For verification, TensorFlow's interpreter has no MediaPipe ops, so `CutTflite` runs the model
cut at them: the TFLite graph runs with the custom ops' outputs as extra inputs, computed in
numpy by a direct transcription of the C++ kernels, and their inputs as extra outputs.
"""

import math
import os

import numpy as np
import onnx
import tensorflow as tf
from tensorflow.lite.python import schema_py_generated as tfl_schema
from tf2onnx import utils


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
