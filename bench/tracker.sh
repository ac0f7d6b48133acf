#!/usr/bin/env bash
# kamen-tracker's end-to-end frame rate on the six GRID clips (--fast to a JSONL file, to a real
# relay, with the preview under Xvfb; paced for reference), side by side with a tracker built
# as the thesis's was (OpenCV + MediaPipe Python) in the same run. With --landmarker instead:
# the Face Landmarker tracker against MediaPipe's own on a 600-frame clip (fps, peak memory,
# time to the first line; bench/tracker_landmarker.py). With --memory: where the Face
# Landmarker tracker's resident memory goes, beside MediaPipe's peak (bench/tracker_memory.py).
# JSON lines on stdout, also kept in bench/results/. Needs scripts/setup.sh --test (MediaPipe
# venv, Xvfb).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
cargo build --quiet --release -p kamen-tracker -p kamen-relay
mkdir -p bench/results
if [[ "${1:-}" == "--landmarker" ]]; then
    python3 bench/tracker_landmarker.py | tee bench/results/tracker_landmarker.jsonl
elif [[ "${1:-}" == "--memory" ]]; then
    python3 bench/tracker_memory.py | tee bench/results/tracker_memory.jsonl
else
    python3 bench/tracker_fps.py | tee bench/results/tracker_fps.jsonl
fi
