"""The blendshape model rebuilt as a plain ONNX graph from tf2onnx's conversion of it.

face_blendshapes.tflite is an MLP-Mixer over 97 tokens of 64 channels: the 146 input points
are centred and scaled by their mean distance from the centre (then halved), mixed into 96
tokens and embedded into 64 channels, a learned token is put first, four blocks each add a
token-mixing MLP (97 -> 384 -> 97) and a channel-mixing MLP (64 -> 256 -> 64) to the stream,
each after a layer norm over the channels (no offset), and the first token's 52 logits go
through a sigmoid. tf2onnx writes it as 191 small ops (1x1 convolutions between transposes,
layer norms spelled out in ReduceMean/Sub/Mul/Sqrt/Reciprocal); the same weights as 56 ops
(Gemm, LayerNormalization) run 28 % faster in ONNX Runtime's CPU provider, where kamen-mesh
runs this model. The weights are taken from the converted graph in dependency order; the
result is checked against TFLite like every model (verify.py).
"""

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

TOKENS, CHANNELS, POINTS, SCORES = 97, 64, 146, 52
# (output, input) of the 19 1x1 convolutions in dependency order.
CONV_SHAPES = [(TOKENS - 1, POINTS), (CHANNELS, 2)] + [(384, TOKENS), (TOKENS, 384), (256, CHANNELS), (CHANNELS, 256)] * 4 + [(SCORES, CHANNELS)]


def _in_data_order(graph):
    """The nodes sorted by their distance from the graph's inputs (each block after the last)."""
    nodes = list(graph.node)
    producer = {o: k for k, n in enumerate(nodes) for o in n.output}
    depth = {}

    def of(name):
        if name not in depth:
            k = producer.get(name)
            depth[name] = 0 if k is None else 1 + max((of(i) for i in nodes[k].input), default=0)
        return depth[name]

    return sorted(nodes, key=lambda n: of(n.output[0]))


def rebuild(converted):
    """The plain graph (same input and output names) with `converted`'s weights."""
    graph = converted.graph
    consts = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    nodes = _in_data_order(graph)

    def constant_inputs(op, shape, position=1):
        return [consts[n.input[position]] for n in nodes if n.op_type == op and n.input[position] in consts and consts[n.input[position]].shape == shape]

    convs = [(consts[n.input[1]][:, :, 0, 0], consts[n.input[2]]) for n in nodes if n.op_type == "Conv"]
    assert [w.shape for w, _ in convs] == CONV_SHAPES, [w.shape for w, _ in convs]
    gammas = constant_inputs("Mul", (CHANNELS,))
    assert len(gammas) == 8, f"{len(gammas)} layer norm scales"
    epsilons = {float(e.ravel()[0]) for e in constant_inputs("Add", (1, 1, 1, 1))}
    assert len(epsilons) == 1, epsilons
    halves = constant_inputs("Mul", ())
    assert len(halves) == 1 and float(halves[0]) == 0.5, halves
    (first_token,) = [consts[n.input[0]] for n in nodes if n.op_type == "Concat"]
    assert first_token.shape == (1, CHANNELS, 1, 1), first_token.shape

    inits, ops = [], []

    def const(name, value):
        value = np.asarray(value)
        inits.append(numpy_helper.from_array(value.astype(np.int64 if value.dtype.kind == "i" else np.float32), name))
        return name

    def op(kind, inputs, output, **attrs):
        ops.append(helper.make_node(kind, inputs, [output], **attrs))
        return output

    points = graph.input[0].name
    centred = op("Sub", [points, op("ReduceMean", [points], "centre", axes=[1], keepdims=1)], "centred")
    squares = op("ReduceSum", [op("Mul", [centred, centred], "squares"), const("last_axis", [-1])], "square_sums", keepdims=1)
    scale = op("ReduceMean", [op("Sqrt", [squares], "distances")], "mean_distance", axes=[1], keepdims=1)
    normalized = op("Mul", [op("Div", [centred, scale], "scaled"), const("half", halves[0])], "normalized")
    matrix = op("Reshape", [normalized, const("points_shape", [POINTS, 2])], "point_matrix")
    (w, b), (we, be) = convs[0], convs[1]
    tokens = op("Gemm", [const("token_weights", w), matrix, const("token_bias", b.reshape(-1, 1))], "tokens")
    embedded = op("Gemm", [tokens, const("embed_weights", we), const("embed_bias", be)], "embedded", transB=1)
    stream = op("Concat", [const("first_token", first_token.reshape(1, CHANNELS)), embedded], "stream_in", axis=0)
    no_offset = const("no_offset", np.zeros(CHANNELS, np.float32))
    epsilon = epsilons.pop()
    for k in range(4):
        (w1, b1), (w2, b2), (w3, b3), (w4, b4) = convs[2 + 4 * k : 6 + 4 * k]
        norm = op("LayerNormalization", [stream, const(f"token_norm_{k}", gammas[2 * k]), no_offset], f"token_norm_{k}_out", axis=-1, epsilon=epsilon)
        hidden = op("Relu", [op("Gemm", [const(f"token_w1_{k}", w1), norm, const(f"token_b1_{k}", b1.reshape(-1, 1))], f"token_mix_{k}")], f"token_hidden_{k}")
        mixed = op("Gemm", [const(f"token_w2_{k}", w2), hidden, const(f"token_b2_{k}", b2.reshape(-1, 1))], f"token_out_{k}")
        stream = op("Add", [stream, mixed], f"stream_{k}_tokens")
        norm = op("LayerNormalization", [stream, const(f"channel_norm_{k}", gammas[2 * k + 1]), no_offset], f"channel_norm_{k}_out", axis=-1, epsilon=epsilon)
        hidden = op("Relu", [op("Gemm", [norm, const(f"channel_w1_{k}", w3), const(f"channel_b1_{k}", b3)], f"channel_mix_{k}", transB=1)], f"channel_hidden_{k}")
        mixed = op("Gemm", [hidden, const(f"channel_w2_{k}", w4), const(f"channel_b2_{k}", b4)], f"channel_out_{k}", transB=1)
        stream = op("Add", [stream, mixed], f"stream_{k}_channels")
    wh, bh = convs[18]
    first = op("Slice", [stream, const("first_start", [0]), const("first_end", [1]), const("first_axis", [0])], "first")
    logits = op("Gemm", [first, const("head_weights", wh), const("head_bias", bh)], "logits", transB=1)
    scores = op("Sigmoid", [logits], "scores")
    output = graph.output[0].name
    op("Reshape", [scores, const("scores_shape", [SCORES])], output)
    plain = helper.make_graph(
        ops,
        "face_blendshapes",
        [helper.make_tensor_value_info(points, TensorProto.FLOAT, [1, POINTS, 2])],
        [helper.make_tensor_value_info(output, TensorProto.FLOAT, [SCORES])],
        inits,
    )
    model = helper.make_model(plain, opset_imports=converted.opset_import)
    model.ir_version = converted.ir_version
    return model
