#!/usr/bin/env python3
"""kamen-tracker against MediaPipe's own trackers on one long clip: speed, memory and start-up.

The clip: the GRID clips one after another (600 frames, 24 s), joined without re-encoding
into a temporary file. Each variant runs REPEATS times; the medians are reported.

Pairs, each kamen variant beside its MediaPipe baseline in the same run:
- `landmarker`: `kamen-tracker CLIP --fast --no-publish --no-preview --jsonl FILE` against
  landmarker_tracker.py (OpenCV + MediaPipe Tasks' FaceLandmarker, blendshapes and matrices on,
  the same JSON line per frame).
- `facemesh`: the same with `--model facemesh` against thesis_tracker.py (OpenCV + FaceMesh,
  the thesis's design).
- `first line`: both Face Landmarker trackers writing their lines to standard output; the time
  from spawning the process to reading its first frame's line (model loading included).
- `jsonl cost`: kamen without `--jsonl`, to price the lines.

Per run: fps (frames over first-to-last processed frame, as each tracker prints it), wall
seconds (spawn to exit), peak resident memory (the child's ru_maxrss from wait4). A stall
probe (worst overshoot of 1 ms sleeps in this process while the variant runs) is printed beside
each figure: a large one means another process took the cores and the figure is noisy.

One JSON line per variant, then a summary line with the ratios and `meets` (kamen faster,
first line sooner, peak memory no higher). Exits 1 when one is not met. Run through
bench/tracker.sh --landmarker (builds, then runs this).
"""

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRACKER = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "kamen-tracker"
MEDIA = Path(os.environ.get("KAMEN_MEDIA_DIR", ROOT.parent / "shared" / "media"))
PYTHON = os.environ.get("KAMEN_MEDIAPIPE_PYTHON", str(ROOT / ".deps/venv-mediapipe/bin/python"))
SUMMARY = re.compile(r"done: (\d+) frames, (\d+) with a face, ([\d.]+) fps mean")
REPEATS = int(os.environ.get("KAMEN_BENCH_REPEATS", "3"))
# Eight clips of 75 frames, two of them twice.
CLIPS = ["bbaf2n", "brbk7n", "lbax4n", "lbbc2a", "lrwp9a", "lwbsza", "bbaf2n", "brbk7n"]


class StallProbe:
    """The worst overshoot of 1 ms sleeps while it runs (other processes' bursts)."""

    def __enter__(self):
        self.worst = 0.0
        self.running = True
        self.thread = threading.Thread(target=self.probe, daemon=True)
        self.thread.start()
        return self

    def probe(self):
        while self.running:
            start = time.perf_counter()
            time.sleep(0.001)
            self.worst = max(self.worst, (time.perf_counter() - start) * 1000 - 1.0)

    def __exit__(self, *_):
        self.running = False
        self.thread.join()


def long_clip(directory):
    listing = Path(directory) / "clips.txt"
    listing.write_text("".join(f"file '{MEDIA / 'video' / 'grid' / name}.mpg'\n" for name in CLIPS))
    clip = Path(directory) / "long.mpg"
    subprocess.run(["ffmpeg", "-loglevel", "error", "-f", "concat", "-safe", "0", "-i", listing,
                    "-c", "copy", clip], check=True)
    return clip


def run(command, env, first_line=False):
    """Runs one tracker; returns wall seconds, peak RSS, stderr, stdout and the first-line time."""
    started = time.perf_counter()
    with StallProbe() as stall, tempfile.TemporaryFile("w+") as err:
        child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=err, env=env, text=True)
        first = None
        if first_line:
            child.stdout.readline()
            first = time.perf_counter() - started
        out = child.stdout.read()
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - started
        err.seek(0)
        stderr = err.read()
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"failed: {' '.join(map(str, command))}\n{stderr}")
    return {"wall_seconds": wall, "peak_rss_mb": usage.ru_maxrss / 1024, "first_line_seconds": first,
            "stall_ms": stall.worst, "stderr": stderr, "stdout": out}


def kamen_run(clip, args, env, first_line=False):
    result = run([TRACKER, clip, "--fast", "--no-publish", "--no-preview", *args], env, first_line)
    match = SUMMARY.search(result["stderr"])
    frames, faces, fps = int(match[1]), int(match[2]), float(match[3])
    return {**result, "frames": frames, "faces": faces, "fps": fps}


def python_run(script, clip, out, first_line=False):
    arguments = [clip] if script == "thesis_tracker.py" else [clip, out]
    result = run([PYTHON, ROOT / "bench" / script, *arguments], dict(os.environ), first_line)
    # thesis_tracker.py prints its summary on stdout, landmarker_tracker.py on stderr.
    text = result["stdout"] if script == "thesis_tracker.py" else result["stderr"]
    summary = json.loads(text.strip().splitlines()[-1])
    fps = (summary["frames"] - 1) / summary["seconds"] if summary["seconds"] else 0.0
    return {**result, "frames": summary["frames"], "faces": summary["faces"], "fps": fps}


def median_of(runs):
    keys = ("fps", "wall_seconds", "peak_rss_mb", "first_line_seconds")
    result = {"frames": runs[0]["frames"], "faces": runs[0]["faces"], "runs": len(runs)}
    for key in keys:
        values = [r[key] for r in runs if r[key] is not None]
        if values:
            result[key] = round(statistics.median(values), 3 if key == "first_line_seconds" else 1)
    result["stall_ms_worst"] = round(max(r["stall_ms"] for r in runs), 1)
    return result


def main():
    if not TRACKER.exists():
        sys.exit(f"{TRACKER} is missing: run bench/tracker.sh --landmarker")
    env = dict(os.environ, XDG_CONFIG_HOME=tempfile.mkdtemp())
    with tempfile.TemporaryDirectory() as tmp:
        clip = long_clip(tmp)
        out = f"{tmp}/out.jsonl"
        variants = {
            "kamen landmarker, JSONL out": lambda: kamen_run(clip, ["--jsonl", out], env),
            "MediaPipe FaceLandmarker (Python), JSON out": lambda: python_run(
                "landmarker_tracker.py", clip, out),
            "kamen facemesh, JSONL out": lambda: kamen_run(
                clip, ["--model", "facemesh", "--jsonl", out], env),
            "thesis design (OpenCV + MediaPipe FaceMesh, Python)": lambda: python_run(
                "thesis_tracker.py", clip, out),
            "kamen landmarker, JSONL to stdout": lambda: kamen_run(
                clip, ["--jsonl", "-"], env, first_line=True),
            "MediaPipe FaceLandmarker (Python), JSON to stdout": lambda: python_run(
                "landmarker_tracker.py", clip, "-", first_line=True),
            "kamen landmarker, no JSONL": lambda: kamen_run(clip, [], env),
        }
        results = {}
        for name, variant in variants.items():
            # Interleaving would be fairer to drift, but each variant's repeats back to back
            # share warm caches the same way on both sides.
            results[name] = median_of([variant() for _ in range(REPEATS)])
            print(json.dumps({"bench": "tracker_landmarker", "variant": name,
                              "clip_frames": results[name]["frames"], **results[name]}), flush=True)

    def ratio(kamen, baseline, key):
        return round(results[kamen][key] / results[baseline][key], 2)

    lm, mp_lm = "kamen landmarker, JSONL out", "MediaPipe FaceLandmarker (Python), JSON out"
    fm, mp_fm = "kamen facemesh, JSONL out", "thesis design (OpenCV + MediaPipe FaceMesh, Python)"
    so, mp_so = "kamen landmarker, JSONL to stdout", "MediaPipe FaceLandmarker (Python), JSON to stdout"
    summary = {
        "landmarker_fps_ratio": ratio(lm, mp_lm, "fps"),
        "landmarker_wall_ratio": ratio(lm, mp_lm, "wall_seconds"),
        "landmarker_peak_rss_ratio": ratio(lm, mp_lm, "peak_rss_mb"),
        "facemesh_fps_ratio": ratio(fm, mp_fm, "fps"),
        "facemesh_peak_rss_ratio": ratio(fm, mp_fm, "peak_rss_mb"),
        "first_line_ratio": ratio(so, mp_so, "first_line_seconds"),
        "jsonl_fps_cost": round(1 - results[lm]["fps"] / results["kamen landmarker, no JSONL"]["fps"], 3),
    }
    meets = {
        "faster": summary["landmarker_fps_ratio"] > 1 and summary["facemesh_fps_ratio"] > 1,
        "starts_sooner": summary["first_line_ratio"] < 1,
        "peak_memory_no_higher": summary["landmarker_peak_rss_ratio"] <= 1,
    }
    print(json.dumps({"bench": "tracker_landmarker", "summary": summary, "meets": meets}), flush=True)
    sys.exit(0 if all(meets.values()) else 1)


if __name__ == "__main__":
    main()
