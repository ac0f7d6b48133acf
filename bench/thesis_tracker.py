#!/usr/bin/env python3
"""The baseline of bench/tracker_fps.py: a tracker built the way the 2022 thesis built its own.

OpenCV reads the video, MediaPipe FaceMesh(refine_landmarks=True) finds the landmarks, and the
thesis's ten values are computed from them as its tracker did (lip gap, roll offset, PnP head
pose with RQ decomposition, lid and iris ratios) and serialized to JSON. Its websocket part
(one new connection per frame) is left out, so this is the baseline's best case.

Usage: thesis_tracker.py VIDEO — prints one JSON line:
{"frames", "faces", "seconds" (first to last processed frame), "wall_seconds" (after imports)}.
Run it with $KAMEN_MEDIAPIPE_PYTHON (scripts/setup.sh --test makes that venv).
"""

import json
import math
import sys
import time

import cv2
import mediapipe as mp
import numpy as np


def dist(a, b):
    return math.hypot(a.x - b.x, a.y - b.y)


def thesis_values(lm, width, height):
    face_2d = np.array(
        [[lm[i].x * width, lm[i].y * height] for i in (33, 263, 1, 61, 291, 152)], dtype=np.float64
    )
    face_3d = np.array(
        [[lm[i].x * width, lm[i].y * height, lm[i].z] for i in (33, 263, 1, 61, 291, 152)],
        dtype=np.float64,
    )
    focal = width
    camera = np.array([[focal, 0, height / 2], [0, focal, width / 2], [0, 0, 1]], dtype=np.float64)
    _, rotation, _ = cv2.solvePnP(face_3d, face_2d, camera, np.zeros((4, 1)))
    matrix, _ = cv2.Rodrigues(rotation)
    angles, *_ = cv2.RQDecomp3x3(matrix)
    return {
        "gap": dist(lm[13], lm[14]),
        "rot": lm[10].x - lm[152].x,
        "nod": angles[0] * 360,
        "turn": angles[1] * 360,
        "blinkR": dist(lm[159], lm[145]) / dist(lm[33], lm[133]),
        "blinkL": dist(lm[386], lm[374]) / dist(lm[362], lm[263]),
        "eye_R_H": dist(lm[468], lm[133]) / dist(lm[33], lm[133]),
        "eye_L_H": dist(lm[473], lm[263]) / dist(lm[362], lm[263]),
        "eye_R_V": dist(lm[468], lm[145]) / max(dist(lm[159], lm[145]), 1e-9),
        "eye_L_V": dist(lm[473], lm[374]) / max(dist(lm[386], lm[374]), 1e-9),
    }


def main():
    started = time.perf_counter()
    mesh = mp.solutions.face_mesh.FaceMesh(max_num_faces=1, refine_landmarks=True)
    capture = cv2.VideoCapture(sys.argv[1])
    frames = faces = 0
    first = last = None
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        result = mesh.process(rgb)
        if result.multi_face_landmarks:
            values = thesis_values(result.multi_face_landmarks[0].landmark, bgr.shape[1], bgr.shape[0])
            json.dumps(values)
            faces += 1
        frames += 1
        last = time.perf_counter()
        if first is None:
            first = last
    seconds = (last - first) if frames > 1 else 0.0
    print(json.dumps({"frames": frames, "faces": faces, "seconds": seconds,
                      "wall_seconds": time.perf_counter() - started}))


if __name__ == "__main__":
    main()
