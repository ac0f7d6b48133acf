#!/usr/bin/env python3
"""MediaPipe Face Mesh reference landmarks for kamen-mesh's parity tests.

Runs MediaPipe 0.10.21 itself (mp.solutions.face_mesh, refine_landmarks=True, otherwise its
defaults) and writes what it finds to .deps/reference/face_mesh.json:

- photos: astronaut.png and grace_hopper.jpg in static-image mode;
- grid_static: every 15th frame of the six GRID clips, each on its own (static mode);
- grid_video: every frame of each GRID clip in video mode (a fresh graph per clip), with the
  crop MediaPipe used on each frame (`roi`, normalized) and whether it came from the detector;
- grid_video_self: how much MediaPipe's own video-mode landmarks move when one pixel of each
  frame changes by one level (its sensitivity, the scale for the free-running comparison);
- no_face: images without a face (regions of the photos and frames, a generated scene);
- crops: sha256 of crops made the way MediaPipe's CPU ImageToTensorCalculator makes them
  (cv2.boxPoints, getPerspectiveTransform, warpPerspective INTER_LINEAR, replicated or zero
  border) for random ROIs, which kamen-mesh's sampling must reproduce bit for bit.

Pixels come from the ffmpeg command line (`ffmpeg -v error -i FILE -an -f rawvideo -pix_fmt
rgb24 -`), exactly as kamen_testdata::decode_video decodes, so both sides see the same bytes;
each image's sha256 is stored and the Rust test checks it. Landmarks are in pixels:
[x * width, y * height, z * width] of MediaPipe's normalized landmarks.

Run with the MediaPipe venv ($KAMEN_MEDIAPIPE_PYTHON, made by scripts/setup.sh --test). The
output is rewritten only when this script, MediaPipe's version or an input file changes.
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys

import cv2
import mediapipe as mp
import numpy as np
from mediapipe.python.solution_base import SolutionBase
from mediapipe.python.solutions import face_mesh as mp_face_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRID_STATIC_STEP = 15
# No-face regions as (source, x, y, width, height); the Rust test cuts the same boxes.
NO_FACE_REGIONS = [
    ("astronaut.png", 0, 256, 160, 256),  # the flag and the suit's sleeve
    ("grace_hopper.jpg", 0, 380, 512, 220),  # uniform, no face
    ("bbaf2n.mpg", 0, 0, 100, 288),  # studio background left of the speaker
]
GENERATED_SIZE = (320, 240)


def decode(path):
    """All frames of a video (or the one of a photo) as uint8 arrays of shape (H, W, 3)."""
    # stdin closed, as Rust's Command::output() leaves it: ffmpeg would read commands from it.
    probe = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height", "-of", "csv=p=0", path],
        check=True,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    ).stdout
    width, height = (int(v) for v in probe.strip().split(","))
    raw = subprocess.run(
        ["ffmpeg", "-v", "error", "-i", path, "-an", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
        check=True,
        capture_output=True,
        stdin=subprocess.DEVNULL,
    ).stdout
    frame = width * height * 3
    assert len(raw) % frame == 0, f"partial frame from ffmpeg for {path}"
    return np.frombuffer(raw, np.uint8).reshape(-1, height, width, 3)


def generated_scene(width, height):
    """A synthetic scene without faces (the Rust test computes the same bytes)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.int64)
    r = (x * 255) // (width - 1)
    g = (y * 255) // (height - 1)
    b = ((x // 20 + y // 20) % 2) * 160 + ((x * 7 + y * 13) % 64)
    disc = (x - width // 3) ** 2 + (y - height // 2) ** 2 < (height // 5) ** 2
    r = np.where(disc, 230, r)
    g = np.where(disc, 200, g)
    b = np.where(disc, 40, b)
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def sha256(data):
    return hashlib.sha256(data).hexdigest()


def faces_of(result, width, height):
    faces = []
    for face in result.multi_face_landmarks or []:
        faces.append([[round(p.x * width, 4), round(p.y * height, 4), round(p.z * width, 4)] for p in face.landmark])
    return faces


def entry(name, image, result):
    height, width, _ = image.shape
    return {
        "name": name,
        "width": width,
        "height": height,
        "rgb_sha256": sha256(np.ascontiguousarray(image).tobytes()),
        "faces": faces_of(result, width, height),
    }


def face_mesh(static):
    return mp.solutions.face_mesh.FaceMesh(
        static_image_mode=static,
        max_num_faces=1,
        refine_landmarks=True,
        min_detection_confidence=0.5,
        min_tracking_confidence=0.5,
    )


class VideoFaceMesh(SolutionBase):
    """mp.solutions.face_mesh.FaceMesh in video mode (same graph, side packets and options)
    that also returns the crops: the graph's face_rects_from_landmarks (next frame's crop) and
    face_rects_from_detections (this frame's crops when the detector ran)."""

    def __init__(self):
        super().__init__(
            binary_graph_path=mp_face_mesh._BINARYPB_FILE_PATH,
            side_inputs={"num_faces": 1, "with_attention": True, "use_prev_landmarks": True},
            calculator_params={
                "facedetectionshortrangecpu__facedetectionshortrange__facedetection__TensorsToDetectionsCalculator.min_score_thresh": 0.5,
                "facelandmarkcpu__ThresholdingCalculator.threshold": 0.5,
            },
            outputs=["multi_face_landmarks", "face_rects_from_landmarks", "face_rects_from_detections"],
        )


def rect_of(r):
    return [r.x_center, r.y_center, r.width, r.height, r.rotation]


def video_entries(clip, frames):
    """Every frame of a clip in video mode, with the crop MediaPipe used for it."""
    graph = VideoFaceMesh()
    out, previous = [], []
    for i, frame in enumerate(frames):
        result = graph.process({"image": frame})
        e = entry(f"{clip}#{i}", frame, result)
        detected = result.face_rects_from_detections or []
        # max_num_faces=1: the detector runs only when no face was tracked.
        crops = [rect_of(r) for r in detected] if detected else previous
        e["detected"] = bool(detected)
        e["roi"] = crops[0] if crops else None
        previous = [rect_of(r) for r in result.face_rects_from_landmarks or []]
        out.append(e)
    graph.close()
    return out


def video_landmarks(frames):
    graph = face_mesh(False)
    out = []
    for frame in frames:
        faces = faces_of(graph.process(frame), frame.shape[1], frame.shape[0])
        out.append(np.array(faces[0])[:, :2] if faces else None)
    graph.close()
    return out


def self_sensitivity(frames):
    """Per-frame mean landmark movement when one pixel per frame is one level brighter."""
    nudged = frames.copy()
    y, x = frames.shape[1] // 2, frames.shape[2] // 2
    nudged[:, y, x, 1] = np.minimum(nudged[:, y, x, 1].astype(np.int32) + 1, 255).astype(np.uint8)
    means = []
    for a, b in zip(video_landmarks(frames), video_landmarks(nudged)):
        means.append(None if a is None or b is None else round(float(np.linalg.norm(a - b, axis=1).mean()), 5))
    return means


def opencv_crops(sources):
    """MediaPipe's crop arithmetic through OpenCV, on random rotated ROIs of two images."""
    rng = np.random.default_rng(1)
    crops = []
    for i in range(48):
        source = "astronaut.png" if i % 3 == 0 else "brbk7n.mpg"
        image = sources[source]
        h, w, _ = image.shape
        cx, cy = np.float32(rng.uniform(-0.1, 1.1) * w), np.float32(rng.uniform(-0.1, 1.1) * h)
        sw, sh = np.float32(rng.uniform(0.2, 1.5) * w), np.float32(rng.uniform(0.2, 1.5) * h)
        rotation = np.float32(rng.uniform(-3.2, 3.2))
        size = 192 if i % 2 == 0 else 128
        border = "replicate" if i % 4 < 2 else "zero"
        # image_to_tensor_converter_opencv.cc: RotatedRect(center, size, rotation * 180.f / M_PI).
        degrees = float(np.float32(rotation * np.float32(180.0))) / np.pi
        corners = cv2.boxPoints(((float(cx), float(cy)), (float(sw), float(sh)), degrees))
        dst = np.array([[0, size], [0, 0], [size, 0], [size, size]], np.float32)
        matrix = cv2.getPerspectiveTransform(corners, dst)
        mode = cv2.BORDER_REPLICATE if border == "replicate" else cv2.BORDER_CONSTANT
        crop = cv2.warpPerspective(image, matrix, (size, size), flags=cv2.INTER_LINEAR, borderMode=mode)
        crops.append({
            "source": source,
            "roi": [float(cx), float(cy), float(sw), float(sh), float(rotation)],
            "size": size,
            "border": border,
            "sha256": sha256(np.ascontiguousarray(crop).tobytes()),
        })
    return crops


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(os.environ.get("KAMEN_DEPS", os.path.join(ROOT, ".deps")), "reference"))
    parser.add_argument("--force", action="store_true", help="rewrite even when up to date")
    args = parser.parse_args()

    media = os.environ.get("KAMEN_MEDIA_DIR", os.path.join(ROOT, "..", "shared", "media"))
    photos_dir = os.environ.get("KAMEN_PHOTOS_DIR", os.path.join(ROOT, ".deps", "photos"))
    photos = {name: os.path.join(photos_dir, name) for name in ("astronaut.png", "grace_hopper.jpg")}
    grid_dir = os.path.join(media, "video", "grid")
    clips = sorted(f[:-4] for f in os.listdir(grid_dir) if f.endswith(".mpg"))
    inputs = list(photos.values()) + [os.path.join(grid_dir, c + ".mpg") for c in clips]

    stamp = hashlib.sha256()
    with open(__file__, "rb") as f:
        stamp.update(f.read())
    stamp.update(mp.__version__.encode())
    for path in inputs:
        with open(path, "rb") as f:
            stamp.update(os.path.basename(path).encode() + hashlib.sha256(f.read()).digest())
    stamp = stamp.hexdigest()
    out_path = os.path.join(args.out, "face_mesh.json")
    if not args.force and os.path.exists(out_path):
        with open(out_path) as f:
            if json.load(f).get("stamp") == stamp:
                print(f"[reference] {out_path} is up to date")
                return 0

    sources = {name: decode(path)[0] for name, path in photos.items()}
    frames = {clip: decode(os.path.join(grid_dir, clip + ".mpg")) for clip in clips}
    sources.update({clip + ".mpg": frames[clip][0] for clip in clips})

    static = face_mesh(True)
    ref = {"stamp": stamp, "mediapipe": mp.__version__, "opencv": cv2.__version__, "grid_static_step": GRID_STATIC_STEP}
    ref["crops"] = opencv_crops(sources)
    ref["photos"] = [entry(name, image, static.process(image)) for name, image in sources.items() if name in photos]
    ref["grid_static"] = [
        entry(f"{clip}#{i}", frames[clip][i], static.process(frames[clip][i]))
        for clip in clips
        for i in range(0, len(frames[clip]), GRID_STATIC_STEP)
    ]
    no_face = []
    for source, x, y, w, h in NO_FACE_REGIONS:
        region = np.ascontiguousarray(sources[source][y : y + h, x : x + w])
        no_face.append(dict(entry(f"{source}[{x},{y},{w},{h}]", region, static.process(region)), source=source, box=[x, y, w, h]))
    scene = generated_scene(*GENERATED_SIZE)
    no_face.append(dict(entry("generated", scene, static.process(scene)), source="generated"))
    ref["no_face"] = no_face
    static.close()

    ref["grid_video"] = {clip: video_entries(clip, frames[clip]) for clip in clips}
    ref["grid_video_self"] = {clip: self_sensitivity(frames[clip]) for clip in clips}

    for e in ref["no_face"]:
        if e["faces"]:
            print(f"[reference] warning: MediaPipe finds a face in the no-face image {e['name']}", file=sys.stderr)
    os.makedirs(args.out, exist_ok=True)
    tmp = out_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(ref, f, separators=(",", ":"))
    os.replace(tmp, out_path)
    found = sum(len(e["faces"]) > 0 for clip in ref["grid_video"].values() for e in clip)
    total = sum(len(clip) for clip in ref["grid_video"].values())
    print(f"[reference] wrote {out_path}: faces in {found}/{total} video frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
