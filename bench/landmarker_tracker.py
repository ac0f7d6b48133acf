#!/usr/bin/env python3
"""A baseline of bench/tracker_fps.py: a tracker built on MediaPipe's Face Landmarker in Python.

OpenCV reads the video; MediaPipe Tasks' FaceLandmarker (face_landmarker.task, VIDEO mode, one
face, blendshapes and transformation matrices on, timestamps from the clip's frame rate) finds
the face; each frame becomes one JSON line like kamen-tracker's `--jsonl` — the 478 landmarks
in pixels, the 52 blendshape scores by name and the transformation matrix — written to OUT
(`-`: standard output, flushed per line as kamen flushes it).

Usage: landmarker_tracker.py VIDEO OUT — prints a summary line on stderr:
{"frames", "faces", "seconds" (first to last processed frame), "wall_seconds" (from start)}.
Run it with $KAMEN_MEDIAPIPE_PYTHON (scripts/setup.sh --test makes that venv).
"""

import json
import os
import sys
import time

T0 = time.perf_counter()

import cv2  # noqa: E402
import mediapipe as mp  # noqa: E402
from mediapipe.tasks.python import BaseOptions, vision  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASK = os.environ.get(
    "KAMEN_FACE_LANDMARKER_TASK", os.path.join(ROOT, ".deps", "face_landmarker", "face_landmarker.task")
)


def main():
    video, out_path = sys.argv[1], sys.argv[2]
    options = vision.FaceLandmarkerOptions(
        base_options=BaseOptions(model_asset_path=TASK),
        running_mode=vision.RunningMode.VIDEO,
        num_faces=1,
        output_face_blendshapes=True,
        output_facial_transformation_matrixes=True,
    )
    landmarker = vision.FaceLandmarker.create_from_options(options)
    capture = cv2.VideoCapture(video)
    if not capture.isOpened():
        sys.exit(f"cannot open {video}")
    fps = capture.get(cv2.CAP_PROP_FPS) or 25.0
    out = sys.stdout if out_path == "-" else open(out_path, "w", buffering=1 << 16)
    frames = faces = 0
    first = last = None
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        height, width = bgr.shape[:2]
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        t_ms = round(frames * 1000 / fps)
        result = landmarker.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb), t_ms)
        line = {"frame": frames, "t_us": t_ms * 1000, "face": bool(result.face_landmarks)}
        if result.face_landmarks:
            faces += 1
            line["landmarks"] = [[p.x * width, p.y * height, p.z * width] for p in result.face_landmarks[0]]
            line["blendshapes"] = {c.category_name: c.score for c in result.face_blendshapes[0]}
            line["matrix"] = result.facial_transformation_matrixes[0].tolist()
        out.write(json.dumps(line) + "\n")
        if out is sys.stdout:
            out.flush()
        frames += 1
        last = time.perf_counter()
        if first is None:
            first = last
    if out is not sys.stdout:
        out.close()
    landmarker.close()
    seconds = (last - first) if frames > 1 else 0.0
    print(json.dumps({"frames": frames, "faces": faces, "seconds": seconds,
                      "wall_seconds": time.perf_counter() - T0}), file=sys.stderr)


if __name__ == "__main__":
    main()
