"""The thesis's ten values, computed with OpenCV the way its tracker did (reference for kamen-rig).

Reads JSON {"width": w, "height": h, "frames": [[[x, y, z] x 478], ...]} (pixels, z x width, as
kamen-mesh gives them) on stdin; writes a JSON list with one object of the ten values per frame.
Needs numpy and opencv (the MediaPipe venv of scripts/setup.sh has both).
"""
import json
import sys

import cv2
import numpy as np

PNP = [33, 263, 1, 61, 291, 152]


def thesis_values(lm, w, h):
    lm = np.asarray(lm, dtype=np.float64)
    norm = np.c_[lm[:, 0] / w, lm[:, 1] / h]

    def d(a, b):
        return float(np.linalg.norm(norm[a] - norm[b]))

    face_2d = lm[PNP, :2]
    face_3d = np.c_[lm[PNP, :2], lm[PNP, 2] / w]  # the recipe: pixel x, y and normalized z
    cam = np.array([[w, 0, w / 2], [0, w, h / 2], [0, 0, 1]], dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(face_3d, face_2d, cam, np.zeros((4, 1)))
    rmat, _ = cv2.Rodrigues(rvec)
    angles = cv2.RQDecomp3x3(rmat)[0]
    return {
        "gap": d(13, 14),
        "rot": float(norm[10][0] - norm[152][0]),
        "nod": angles[0] * 360,
        "turn": angles[1] * 360,
        "blinkR": d(159, 145) / d(33, 133),
        "blinkL": d(386, 374) / d(362, 263),
        "eye_R_H": d(468, 133) / d(33, 133),
        "eye_L_H": d(473, 263) / d(362, 263),
        "eye_R_V": d(468, 145) / d(159, 145),
        "eye_L_V": d(473, 374) / d(386, 374),
    }


def main():
    data = json.load(sys.stdin)
    w, h = data["width"], data["height"]
    json.dump([thesis_values(f, w, h) for f in data["frames"]], sys.stdout)


if __name__ == "__main__":
    main()
