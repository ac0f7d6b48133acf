#!/usr/bin/env python3
"""MediaPipe reference output for kamen-mesh's parity tests, for both of its pipelines.

Runs MediaPipe 0.10.21 itself and writes what it finds to .deps/reference/:

face_landmarker.json: MediaPipe Tasks' FaceLandmarker (face_landmarker.task, num_faces=1,
output_face_blendshapes and output_facial_transformation_matrixes on, otherwise its defaults):
- photos: the two photos in IMAGE mode;
- grid_static: every 15th frame of the six GRID clips, each on its own (IMAGE mode);
- grid_video: every frame of each GRID clip in VIDEO mode (a fresh landmarker per clip),
  timestamps from the clip's frame rate (frame i at i * 1000 / fps ms);
- no_face: the no-face images below, IMAGE mode.
Each face has its landmarks (pixels, as below), the 52 blendshape scores in MediaPipe's order
and the 4x4 facial transformation matrix (rows).

face_mesh.json: the legacy FaceMesh solution (mp.solutions.face_mesh, refine_landmarks=True,
otherwise its defaults):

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

Run with the MediaPipe venv ($KAMEN_MEDIAPIPE_PYTHON, made by scripts/setup.sh --test, which
also fetches face_landmarker.task to $KAMEN_FACE_LANDMARKER_TASK). The output is rewritten only
when this script, MediaPipe's version or an input file changes.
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
from mediapipe.tasks.python import BaseOptions
from mediapipe.tasks.python import vision

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRID_STATIC_STEP = 15
# No-face regions as (source, x, y, width, height); the Rust test cuts the same boxes.
NO_FACE_REGIONS = [
    ("astronaut.png", 0, 256, 160, 256),  # the flag and the suit's sleeve
    ("grace_hopper.jpg", 0, 380, 512, 220),  # uniform, no face
    ("bbaf2n.mpg", 0, 0, 100, 288),  # studio background left of the speaker
]
GENERATED_SIZE = (320, 240)


def video_stream(path, entries):
    """ffprobe's values of the first video stream (`entries`, comma-separated), as strings."""
    # stdin closed, as Rust's Command::output() leaves it: ffmpeg would read commands from it.
    out = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", f"stream={entries}", "-of", "csv=p=0", path],
        check=True,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    ).stdout
    return out.strip().split(",")


def frame_rate(path):
    """The video's frame rate (ffprobe's r_frame_rate, e.g. 25/1), 0 for a photo."""
    num, den = (int(v) for v in video_stream(path, "r_frame_rate")[0].split("/"))
    return num / den if den else 0.0


def decode(path):
    """All frames of a video (or the one of a photo) as uint8 arrays of shape (H, W, 3)."""
    width, height = (int(v) for v in video_stream(path, "width,height"))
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


def face_landmarker_task():
    return os.environ.get("KAMEN_FACE_LANDMARKER_TASK", os.path.join(ROOT, ".deps", "face_landmarker", "face_landmarker.task"))


def face_landmarker(video):
    """MediaPipe Tasks' FaceLandmarker with blendshapes and transformation matrices."""
    options = vision.FaceLandmarkerOptions(
        base_options=BaseOptions(model_asset_path=face_landmarker_task()),
        running_mode=vision.RunningMode.VIDEO if video else vision.RunningMode.IMAGE,
        num_faces=1,
        output_face_blendshapes=True,
        output_facial_transformation_matrixes=True,
    )
    return vision.FaceLandmarker.create_from_options(options)


def landmarker_entry(name, image, result):
    """An image's entry: per face its landmarks (pixels), 52 scores and 4x4 matrix."""
    height, width, _ = image.shape
    faces = []
    for i, landmarks in enumerate(result.face_landmarks):
        scores = result.face_blendshapes[i] if i < len(result.face_blendshapes) else []
        matrix = result.facial_transformation_matrixes[i] if i < len(result.facial_transformation_matrixes) else None
        faces.append({
            "landmarks": [[round(p.x * width, 4), round(p.y * height, 4), round(p.z * width, 4)] for p in landmarks],
            "blendshapes": [round(c.score, 6) for c in scores],
            "blendshape_names": [c.category_name for c in scores],
            # Unrounded: rotations are compared to well under a degree.
            "matrix": None if matrix is None else [[float(v) for v in row] for row in matrix],
        })
    return {
        "name": name,
        "width": width,
        "height": height,
        "rgb_sha256": sha256(np.ascontiguousarray(image).tobytes()),
        "faces": faces,
    }


def landmarker_image(landmarker, name, image):
    return landmarker_entry(name, image, landmarker.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(image))))


def landmarker_video(clip, frames, fps):
    """Every frame of a clip in VIDEO mode, frame i at i * 1000 / fps ms."""
    landmarker = face_landmarker(video=True)
    out = []
    for i, frame in enumerate(frames):
        timestamp_ms = int(i * 1000 / fps)
        result = landmarker.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=frame), timestamp_ms)
        out.append(dict(landmarker_entry(f"{clip}#{i}", frame, result), timestamp_ms=timestamp_ms))
    landmarker.close()
    return out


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
    inputs = list(photos.values()) + [os.path.join(grid_dir, c + ".mpg") for c in clips] + [face_landmarker_task()]

    stamp = hashlib.sha256()
    with open(__file__, "rb") as f:
        stamp.update(f.read())
    stamp.update(mp.__version__.encode())
    for path in inputs:
        with open(path, "rb") as f:
            stamp.update(os.path.basename(path).encode() + hashlib.sha256(f.read()).digest())
    stamp = stamp.hexdigest()
    out_path = os.path.join(args.out, "face_mesh.json")
    landmarker_path = os.path.join(args.out, "face_landmarker.json")
    if not args.force and all(stamp_of(p) == stamp for p in (out_path, landmarker_path)):
        print(f"[reference] {out_path} and {landmarker_path} are up to date")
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
    # (name, image, where the Rust test finds it)
    no_face = [
        (f"{source}[{x},{y},{w},{h}]", np.ascontiguousarray(sources[source][y : y + h, x : x + w]), {"source": source, "box": [x, y, w, h]})
        for source, x, y, w, h in NO_FACE_REGIONS
    ]
    no_face.append(("generated", generated_scene(*GENERATED_SIZE), {"source": "generated"}))
    ref["no_face"] = [dict(entry(name, image, static.process(image)), **where) for name, image, where in no_face]
    static.close()

    ref["grid_video"] = {clip: video_entries(clip, frames[clip]) for clip in clips}
    ref["grid_video_self"] = {clip: self_sensitivity(frames[clip]) for clip in clips}

    write(out_path, ref)

    landmarker = face_landmarker(video=False)
    lm = {"stamp": stamp, "mediapipe": mp.__version__, "grid_static_step": GRID_STATIC_STEP}
    lm["photos"] = [landmarker_image(landmarker, name, image) for name, image in sources.items() if name in photos]
    lm["grid_static"] = [
        landmarker_image(landmarker, f"{clip}#{i}", frames[clip][i]) for clip in clips for i in range(0, len(frames[clip]), GRID_STATIC_STEP)
    ]
    lm["no_face"] = [dict(landmarker_image(landmarker, name, image), **where) for name, image, where in no_face]
    landmarker.close()
    lm["grid_video"] = {clip: landmarker_video(clip, frames[clip], frame_rate(os.path.join(grid_dir, clip + ".mpg"))) for clip in clips}
    write(landmarker_path, lm)
    return 0


def stamp_of(path):
    try:
        with open(path) as f:
            return json.load(f).get("stamp")
    except (OSError, ValueError):
        return None


def write(path, ref):
    for e in ref["no_face"]:
        if e["faces"]:
            print(f"[reference] warning: MediaPipe finds a face in the no-face image {e['name']} ({path})", file=sys.stderr)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(ref, f, separators=(",", ":"))
    os.replace(tmp, path)
    found = sum(len(e["faces"]) > 0 for clip in ref["grid_video"].values() for e in clip)
    total = sum(len(clip) for clip in ref["grid_video"].values())
    print(f"[reference] wrote {path}: faces in {found}/{total} video frames")


if __name__ == "__main__":
    sys.exit(main())
