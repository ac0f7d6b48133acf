#!/usr/bin/env python3
"""MediaPipe's side of bench/mesh_speed.rs: times MediaPipe on the frames kamen-mesh sees.

Two pipelines (`--model`):
- landmarker: MediaPipe Tasks' FaceLandmarker (face_landmarker.task, VIDEO mode, one face,
  output_face_blendshapes and output_facial_transformation_matrixes on), timestamps from the
  clip's frame rate, continuing from pass to pass;
- facemesh: the legacy FaceMesh(refine_landmarks=True) in video mode.

Timing mode (`CLIP`): driven over stdin/stdout by the Rust benchmark so the two alternate pass
by pass on one machine. It decodes the clip with the same ffmpeg command line as
kamen_testdata, starts one instance (its first frames load the graph and run the detector,
untimed), prints {"ready": frames}, then for each line "pass" on stdin sends every frame of the
clip through that instance in order, as one continuing video, and prints one JSON line with
the wall time of each call in ms, the process CPU time of the pass in ms and the frames with a
face. The line "breakdown" (landmarker only) times variants on the same frames — IMAGE mode
(the detector on every frame), VIDEO mode without blendshapes and matrices, and the face
detector task alone — to show where MediaPipe's time goes.

Start-up mode (`--startup RAW WIDTH HEIGHT`): imports MediaPipe, creates the pipeline, runs it
on one packed RGB frame read from RAW and prints the time of each step and the process's peak
resident memory (VmHWM), then exits.

Run it with $KAMEN_MEDIAPIPE_PYTHON (scripts/setup.sh --test makes that venv).
"""

import argparse
import json
import os
import sys
import time

T0 = time.perf_counter()

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def face_landmarker_task():
    return os.environ.get("KAMEN_FACE_LANDMARKER_TASK", os.path.join(ROOT, ".deps", "face_landmarker", "face_landmarker.task"))


def make(model, mode="VIDEO", extras=True):
    """The pipeline: a callable (frame, timestamp ms) -> whether a face was found, and close()."""
    import mediapipe as mp

    if model == "facemesh":
        mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1, refine_landmarks=True)
        return (lambda frame, _ms: bool(mesh.process(frame).multi_face_landmarks)), mesh.close
    from mediapipe.tasks.python import BaseOptions, vision

    if model == "detector":
        options = vision.FaceDetectorOptions(base_options=BaseOptions(model_asset_buffer=detector_model()), running_mode=vision.RunningMode.IMAGE)
        detector = vision.FaceDetector.create_from_options(options)
        return (lambda frame, _ms: bool(detector.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=frame)).detections)), detector.close
    options = vision.FaceLandmarkerOptions(
        base_options=BaseOptions(model_asset_path=face_landmarker_task()),
        running_mode=getattr(vision.RunningMode, mode),
        num_faces=1,
        output_face_blendshapes=extras,
        output_facial_transformation_matrixes=extras,
    )
    landmarker = vision.FaceLandmarker.create_from_options(options)

    def run(frame, ms):
        image = mp.Image(image_format=mp.ImageFormat.SRGB, data=frame)
        result = landmarker.detect_for_video(image, ms) if mode == "VIDEO" else landmarker.detect(image)
        return bool(result.face_landmarks)

    return run, landmarker.close


def detector_model():
    """The Landmarker bundle's face detector, for a FaceDetector task of its own."""
    import zipfile

    with zipfile.ZipFile(face_landmarker_task()) as task:
        return task.read("face_detector.tflite")


class Clock:
    """Timestamps in ms from the clip's frame rate, rising across passes."""

    def __init__(self, fps):
        self.fps, self.frame = fps, 0

    def next(self):
        ms = int(self.frame * 1000 / self.fps)
        self.frame += 1
        return ms


def one_pass(run, frames, clock):
    wall, faces = [], 0
    cpu0 = time.process_time()
    for frame in frames:
        ms = clock.next()
        t0 = time.perf_counter()
        faces += run(frame, ms)
        wall.append((time.perf_counter() - t0) * 1000.0)
    return {"wall_ms": wall, "cpu_ms": (time.process_time() - cpu0) * 1000.0, "faces": faces}


def median(values):
    return sorted(values)[len(values) // 2]


def breakdown(frames, fps):
    """Median ms per frame of each variant, after one untimed pass."""
    out = {}
    for name, (model, mode, extras) in {
        "video_full_ms": ("landmarker", "VIDEO", True),
        "video_landmarks_only_ms": ("landmarker", "VIDEO", False),
        "image_mode_ms": ("landmarker", "IMAGE", True),
        "face_detector_task_ms": ("detector", "IMAGE", False),
    }.items():
        run, close = make(model, mode, extras)
        clock = Clock(fps)
        one_pass(run, frames, clock)
        out[name] = round(median(one_pass(run, frames, clock)["wall_ms"] + one_pass(run, frames, clock)["wall_ms"]), 3)
        close()
    return out


def vm_hwm_kib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def startup(model, raw, width, height):
    t_start = time.perf_counter()
    import mediapipe as mp  # noqa: F401  (the import is part of the start-up)
    import numpy as np

    t_import = time.perf_counter()
    run, close = make(model)
    t_create = time.perf_counter()
    with open(raw, "rb") as f:
        frame = np.frombuffer(f.read(), np.uint8).reshape(height, width, 3)
    t_read = time.perf_counter()
    face = run(frame, 0)
    t_first = time.perf_counter()
    print(json.dumps({
        "mediapipe": mp.__version__,
        "face": face,
        "interpreter_ms": round((t_start - T0) * 1000.0, 1),
        "import_ms": round((t_import - t_start) * 1000.0, 1),
        "create_ms": round((t_create - t_import) * 1000.0, 1),
        "first_frame_ms": round((t_first - t_read) * 1000.0, 1),
        "vm_hwm_kib": vm_hwm_kib(),
    }), flush=True)
    close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clip", nargs="?", help="the video to time (timing mode)")
    parser.add_argument("--model", choices=["landmarker", "facemesh"], default="landmarker")
    parser.add_argument("--startup", nargs=3, metavar=("RAW", "WIDTH", "HEIGHT"), help="start-up mode")
    args = parser.parse_args()
    if args.startup:
        raw, width, height = args.startup
        return startup(args.model, raw, int(width), int(height))

    import mediapipe as mp

    from mediapipe_reference import decode, frame_rate  # the parity reference's ffmpeg decoding

    frames = decode(args.clip)
    fps = frame_rate(args.clip)
    run, close = make(args.model)
    clock = Clock(fps)
    one_pass(run, frames[:10], clock)  # warm-up: graph start, models, first detection
    print(json.dumps({"ready": len(frames), "mediapipe": mp.__version__}), flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == "pass":
            print(json.dumps(one_pass(run, frames, clock)), flush=True)
        elif command == "breakdown" and args.model == "landmarker":
            print(json.dumps(breakdown(frames, fps)), flush=True)
        else:
            break
    close()


if __name__ == "__main__":
    sys.exit(main())
