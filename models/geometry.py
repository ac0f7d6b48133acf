"""The face geometry pipeline's metadata (geometry_pipeline_metadata_landmarks.binarypb) as JSON.

The binarypb is a `mediapipe.tasks.vision.face_geometry.proto.GeometryPipelineMetadata`
(geometry_pipeline_metadata.proto, mesh_3d.proto): the canonical face mesh (468 vertices of
position XYZ in centimetres + texture UV) and the weighted landmark basis of the Procrustes
solver. kamen-mesh needs the vertex positions and the weights; they are decoded here straight
from the protobuf wire format (no generated code needed) and written with the source's hash and
licence.
"""

import hashlib
import json
import struct

import numpy as np

# Field numbers of the messages (proto2).
METADATA_CANONICAL_MESH, METADATA_BASIS, METADATA_INPUT_SOURCE = 1, 2, 3
MESH_VERTEX_TYPE, MESH_PRIMITIVE_TYPE, MESH_VERTEX_BUFFER, MESH_INDEX_BUFFER = 1, 2, 3, 4
REF_LANDMARK_ID, REF_WEIGHT = 1, 2
VERTEX_PT_SIZE = 5  # VERTEX_PT: x, y, z, u, v
FACE_LANDMARK_PIPELINE = 1


def _varint(buf, pos):
    value, shift = 0, 0
    while True:
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def _fields(buf):
    """(field number, wire type, value) of every field; LEN values stay bytes."""
    pos, out = 0, []
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos : pos + 8], pos + 8
        elif wire == 2:
            length, pos = _varint(buf, pos)
            value, pos = buf[pos : pos + length], pos + length
        elif wire == 5:
            value, pos = buf[pos : pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        out.append((number, wire, value))
    return out


def _floats(fields, number):
    """A repeated float field, packed or not."""
    values = []
    for n, _, data in fields:
        if n == number:  # packed (LEN) or one fixed32: little-endian floats either way
            values.extend(struct.unpack(f"<{len(data) // 4}f", data))
    return values


def parse(data):
    """Input source, canonical vertex positions [[x, y, z]] and {landmark id: weight}."""
    fields = _fields(data)
    input_source = next((v for n, w, v in fields if n == METADATA_INPUT_SOURCE), 0)
    mesh = _fields(next(v for n, w, v in fields if n == METADATA_CANONICAL_MESH))
    vertex_type = next((v for n, w, v in mesh if n == MESH_VERTEX_TYPE), 0)
    assert vertex_type == 0, f"canonical mesh vertex type {vertex_type} is not VERTEX_PT"
    buffer = _floats(mesh, MESH_VERTEX_BUFFER)
    assert len(buffer) % VERTEX_PT_SIZE == 0, "vertex buffer is not whole VERTEX_PT vertices"
    positions = [buffer[i : i + 3] for i in range(0, len(buffer), VERTEX_PT_SIZE)]
    weights = {}
    for n, w, value in fields:
        if n == METADATA_BASIS:
            ref = _fields(value)
            landmark = next((v for k, _, v in ref if k == REF_LANDMARK_ID), 0)
            weight = _floats(ref, REF_WEIGHT)
            weights[landmark] = weight[0] if weight else 0.0
    return input_source, positions, weights


def _short(value):
    """The shortest decimal that reads back to the same float32."""
    return float(np.format_float_positional(np.float32(value), unique=True, trim="-"))


def write_json(binarypb_path, origin, json_path):
    """Writes the canonical face and the Procrustes weights; returns the source's sha256."""
    with open(binarypb_path, "rb") as f:
        data = f.read()
    input_source, positions, weights = parse(data)
    # DEFAULT (0) means FACE_LANDMARK_PIPELINE; the detection pipeline rewrites depths instead.
    assert input_source in (0, FACE_LANDMARK_PIPELINE), f"input source {input_source}"
    assert len(positions) == 468, f"{len(positions)} canonical vertices, expected 468"
    assert weights and all(0 <= k < len(positions) and v > 0 for k, v in weights.items()), weights
    source_sha256 = hashlib.sha256(data).hexdigest()
    document = {
        "about": "MediaPipe's canonical face (vertex positions, centimetres) and the Procrustes "
        "landmark weights of its face geometry pipeline, for kamen-mesh's facial transformation "
        f"matrix; decoded by models/convert.py from {origin}",
        "source_sha256": source_sha256,
        "license": "Apache-2.0; Copyright 2023 The MediaPipe Authors (see models/README.md)",
        # float32 values, written as the shortest decimals that read back to the same float32.
        "canonical_landmarks": [[_short(c) for c in p] for p in positions],
        "procrustes_weights": [[k, _short(weights[k])] for k in sorted(weights)],
    }
    # One point per line: readable, and diffs show which vertex changed.
    lines = []
    for key, value in document.items():
        if isinstance(value, list):
            rows = ",\n".join(f"    {json.dumps(row)}" for row in value)
            lines.append(f"  {json.dumps(key)}: [\n{rows}\n  ]")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value)}")
    with open(json_path, "w") as f:
        f.write("{\n" + ",\n".join(lines) + "\n}\n")
    return source_sha256
