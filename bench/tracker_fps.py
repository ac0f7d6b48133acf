#!/usr/bin/env python3
"""kamen-tracker's end-to-end frame rate on the GRID clips, side by side with the thesis's design.

Variants, each run once per clip (six clips, 75 frames each):
- kamen --fast, JSONL out       `kamen-tracker CLIP --fast --no-publish --no-preview --jsonl FILE`
- kamen --fast, to the relay    ... --fast --no-preview --relay ws://127.0.0.1:PORT (a real relay)
- kamen --fast, preview (Xvfb)  `xvfb-run -a kamen-tracker CLIP --fast --no-publish`
- kamen paced, to the relay     ... --no-preview --relay ...: the clip's own 25 fps, for reference
- baseline: thesis_tracker.py (OpenCV + MediaPipe FaceMesh + the thesis's values), same clips.

The frame rate is frames over the time from the first processed frame to the last (what the
tracker prints in its summary), so model loading is left out on both sides; wall seconds
(with start-up) are reported too. One JSON line per variant on stdout, with the ratio to the
baseline. Run through bench/tracker.sh (builds, then runs this).
"""

import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release"
TRACKER = TARGET / "kamen-tracker"
RELAY = TARGET / "kamen-relay"
MEDIA = Path(os.environ.get("KAMEN_MEDIA_DIR", ROOT.parent / "shared" / "media"))
PYTHON = os.environ.get("KAMEN_MEDIAPIPE_PYTHON", str(ROOT / ".deps/venv-mediapipe/bin/python"))
SUMMARY = re.compile(r"done: (\d+) frames, (\d+) with a face, ([\d.]+) fps mean")
TOKEN = "bench-token"


def clips():
    return sorted((MEDIA / "video" / "grid").glob("*.mpg"))


def run_tracker(command, env=None):
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        sys.exit(f"failed: {' '.join(map(str, command))}\n{done.stderr}")
    match = SUMMARY.search(done.stderr)
    frames, faces, fps = int(match[1]), int(match[2]), float(match[3])
    sent = re.search(r"relay: (\d+) of (\d+) frames sent", done.stderr)
    return {
        "frames": frames,
        "faces": faces,
        "seconds": (frames - 1) / fps if fps > 0 else 0.0,
        "wall_seconds": wall,
        "sent": int(sent[1]) if sent else None,
    }


def run_baseline(clip):
    started = time.perf_counter()
    done = subprocess.run([PYTHON, ROOT / "bench" / "thesis_tracker.py", clip],
                          capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        sys.exit(f"baseline failed on {clip}:\n{done.stderr}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # The whole process, interpreter and imports included, as for the tracker.
    result["wall_seconds"] = time.perf_counter() - started
    return result


def total(runs):
    frames = sum(r["frames"] for r in runs)
    # Per clip, N frames span N-1 intervals.
    seconds = sum(r["seconds"] for r in runs)
    result = {
        "frames": frames,
        "faces": sum(r["faces"] for r in runs),
        "fps": round(sum(r["frames"] - 1 for r in runs) / seconds, 1) if seconds else 0.0,
        "wall_seconds": round(sum(r["wall_seconds"] for r in runs), 2),
    }
    if runs and runs[0].get("sent") is not None:
        result["sent"] = sum(r["sent"] for r in runs)
    return result


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main():
    for binary in (TRACKER, RELAY):
        if not binary.exists():
            sys.exit(f"{binary} is missing: run bench/tracker.sh")
    port = free_port()
    relay = subprocess.Popen([RELAY, "--port", str(port), "--token", TOKEN],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    sys.exit("the relay did not start")
                time.sleep(0.05)
        env = dict(os.environ, XDG_CONFIG_HOME=tempfile.mkdtemp())
        url = f"ws://127.0.0.1:{port}"
        with tempfile.TemporaryDirectory() as tmp:
            variants = {
                "kamen --fast, JSONL out": lambda c: [TRACKER, c, "--fast", "--no-publish",
                                                       "--no-preview", "--jsonl", f"{tmp}/out.jsonl"],
                "kamen --fast, to the relay": lambda c: [TRACKER, c, "--fast", "--no-preview",
                                                          "--relay", url, "--token", TOKEN],
                "kamen --fast, preview (Xvfb)": lambda c: ["xvfb-run", "-a", TRACKER, c, "--fast",
                                                            "--no-publish"],
                "kamen paced, to the relay": lambda c: [TRACKER, c, "--no-preview", "--relay", url,
                                                         "--token", TOKEN],
            }
            baseline = total([run_baseline(c) for c in clips()])
            baseline_name = "thesis design (OpenCV + MediaPipe Python)"
            print(json.dumps({"bench": "tracker_fps", "variant": baseline_name, **baseline}),
                  flush=True)
            for name, command in variants.items():
                result = total([run_tracker(command(c), env) for c in clips()])
                if "--fast" in name:
                    result["ratio_vs_baseline"] = round(result["fps"] / baseline["fps"], 2)
                print(json.dumps({"bench": "tracker_fps", "variant": name, **result,
                                  "baseline": baseline_name}), flush=True)
    finally:
        relay.terminate()
        relay.wait()


if __name__ == "__main__":
    main()
