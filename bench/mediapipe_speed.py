#!/usr/bin/env python3
"""MediaPipe's side of bench/mesh_speed.rs: times FaceMesh(refine_landmarks=True) in video mode.

Driven over stdin/stdout by the Rust benchmark so the two alternate pass by pass on one
machine: it decodes the clip with the same ffmpeg command line as kamen_testdata, starts one
FaceMesh (its first frames load the graph and run the detector, untimed), prints
{"ready": frames}, then for each line "pass" on stdin sends every frame of the clip through
that FaceMesh in order, as one continuing video, and prints one JSON line with the wall time of
each process() call in ms, the process CPU time of the pass in ms and the frames with a face.
Run it with $KAMEN_MEDIAPIPE_PYTHON (scripts/setup.sh --test makes that venv).
"""

import json
import sys
import time

import mediapipe as mp

from mediapipe_reference import decode  # the same ffmpeg decoding as the parity reference


def one_pass(mesh, frames):
    wall = []
    faces = 0
    cpu0 = time.process_time()
    for frame in frames:
        t0 = time.perf_counter()
        result = mesh.process(frame)
        wall.append((time.perf_counter() - t0) * 1000.0)
        faces += bool(result.multi_face_landmarks)
    cpu = (time.process_time() - cpu0) * 1000.0
    return {"wall_ms": wall, "cpu_ms": cpu, "faces": faces}


def main():
    frames = decode(sys.argv[1])
    mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1, refine_landmarks=True)
    one_pass(mesh, frames[:10])  # warm-up: graph start, models, first detection
    print(json.dumps({"ready": len(frames), "mediapipe": mp.__version__}), flush=True)
    for line in sys.stdin:
        if line.strip() != "pass":
            break
        print(json.dumps(one_pass(mesh, frames)), flush=True)
    mesh.close()


if __name__ == "__main__":
    main()
