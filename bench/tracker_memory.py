#!/usr/bin/env python3
"""Where kamen-tracker's resident memory goes, beside MediaPipe's Face Landmarker tracker.

Runs `kamen-tracker CLIP --fast --no-publish --no-preview --jsonl -` on bench/tracker_landmarker.py's
600-frame clip, and once it has written LINES frames (steady state: the models are loaded and
the peak is reached), reads /proc/PID/smaps and groups the resident pages:

- `heap and anonymous`: malloc's heap and anonymous mappings (compiled models, buffers);
- `onnxruntime and openvino`: the libraries in onnxruntime-openvino's wheel directory;
- `opencv's extra libraries`: shared libraries the process maps only because Debian's OpenCV
  links GDAL, GDCM, poppler and Qt (reachable in the DT_NEEDED graph only through them), which
  the tracker never calls on this path;
- `other libraries` and `kamen-tracker` (the binary).

Then MediaPipe's tracker (bench/landmarker_tracker.py) on the same clip, for its peak (ru_maxrss).
One JSON line each, then a summary with kamen's peak with and without OpenCV's extra libraries
against MediaPipe's. Run through bench/tracker.sh --memory.
"""

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from tracker_landmarker import ROOT, TRACKER, long_clip, python_run

LINES = 300
# Libraries whose dependencies are the "extra" ones, by soname prefix.
EXTRA_ROOTS = re.compile(r"lib(gdal|gdcm|Qt5|poppler)")


def needed(path):
    dynamic = subprocess.run(["readelf", "-d", path], capture_output=True, text=True).stdout
    return re.findall(r"\(NEEDED\).*\[(.*)\]", dynamic)


def extra_libraries(env):
    """Real paths of the libraries reachable from the binary only through EXTRA_ROOTS."""
    listing = subprocess.run(["ldd", TRACKER], capture_output=True, text=True, env=env).stdout
    paths = {m[1]: os.path.realpath(m[2]) for m in re.finditer(r"^\s*(\S+) => (\S+)", listing, re.M)}
    graph = {name: needed(path) for name, path in paths.items()}
    reachable, stack = set(), list(needed(TRACKER))
    while stack:
        name = stack.pop()
        if name in reachable or name not in graph or EXTRA_ROOTS.match(name):
            continue
        reachable.add(name)
        stack += graph[name]
    return {paths[name] for name in set(paths) - reachable}


def resident_by_group(pid, extras):
    default = ROOT / ".deps" / "onnxruntime-openvino" / "libonnxruntime.so"
    deps = str(Path(os.environ.get("KAMEN_ORT_OPENVINO_DYLIB", default)).resolve().parent)
    groups = {"heap and anonymous": 0, "onnxruntime and openvino": 0, "opencv's extra libraries": 0,
              "other libraries": 0, "kamen-tracker": 0}
    mapping = None
    for line in open(f"/proc/{pid}/smaps"):
        if re.match(r"^[0-9a-f]+-[0-9a-f]+ ", line):
            fields = line.split()
            mapping = os.path.realpath(fields[5]) if len(fields) > 5 and fields[5].startswith("/") else None
        elif line.startswith("Rss:"):
            kib = int(line.split()[1])
            if mapping is None:
                group = "heap and anonymous"
            elif mapping == os.path.realpath(TRACKER):
                group = "kamen-tracker"
            elif mapping.startswith(deps):
                group = "onnxruntime and openvino"
            elif mapping in extras:
                group = "opencv's extra libraries"
            else:
                group = "other libraries"
            groups[group] += kib
    status = open(f"/proc/{pid}/status").read()
    peak = int(re.search(r"VmHWM:\s+(\d+)", status)[1])
    return {k: round(v / 1024, 1) for k, v in groups.items()}, round(peak / 1024, 1)


def main():
    if not TRACKER.exists():
        sys.exit(f"{TRACKER} is missing: run bench/tracker.sh --memory")
    env = dict(os.environ, XDG_CONFIG_HOME=tempfile.mkdtemp())
    extras = extra_libraries(env)
    with tempfile.TemporaryDirectory() as tmp:
        clip = long_clip(tmp)
        child = subprocess.Popen([TRACKER, clip, "--fast", "--no-publish", "--no-preview", "--jsonl", "-"],
                                 stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
        for _ in range(LINES):
            child.stdout.readline()
        groups, peak = resident_by_group(child.pid, extras)
        child.stdout.read()
        child.wait()
        kamen = {"bench": "tracker_memory", "variant": "kamen landmarker", "after_lines": LINES,
                 "peak_mb": peak, "resident_mb": groups, "extra_library_count": len(extras)}
        print(json.dumps(kamen), flush=True)
        mp_peak = python_run("landmarker_tracker.py", clip, f"{tmp}/out.jsonl")["peak_rss_mb"]
    print(json.dumps({"bench": "tracker_memory", "variant": "MediaPipe FaceLandmarker (Python)",
                      "peak_mb": round(mp_peak, 1)}), flush=True)
    without = round(peak - groups["opencv's extra libraries"], 1)
    print(json.dumps({"bench": "tracker_memory", "summary": {
        "kamen_peak_vs_mediapipe": round(peak / mp_peak, 2),
        "kamen_peak_without_opencv_extras_mb": without,
        "without_extras_vs_mediapipe": round(without / mp_peak, 2)}}), flush=True)


if __name__ == "__main__":
    main()
