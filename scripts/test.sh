#!/usr/bin/env bash
# Runs every test of the project: the README's test command, and all that .ci/run does.
# Sets the machine up first (scripts/setup.sh --test), then checks formatting and lints, then
# runs unit, integration, parity, browser and end-to-end tests. Prints the time of each stage.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh

timings=()
stage() {
    local name=$1 t0=$SECONDS
    shift
    printf '\n\033[1m=== %s\033[0m\n' "$name"
    "$@"
    timings+=("$(printf '%-28s %5d s' "$name" $((SECONDS - t0)))")
}
report() {
    printf '\n=== stage times\n'
    printf '%s\n' "${timings[@]}"
    printf '%-28s %5d s\n' total "$SECONDS"
}
trap report EXIT

stage setup scripts/setup.sh --test
stage "cargo fmt" cargo fmt --all -- --check
stage "cargo clippy" cargo clippy --workspace --all-targets --release -- -D warnings
stage "cargo clippy (wasm)" cargo clippy -p kamen-animator --target wasm32-unknown-unknown --release -- -D warnings
# MediaPipe itself (FaceLandmarker and FaceMesh) for kamen-mesh's parity tests (rewritten only when stale).
stage "mediapipe reference" "$KAMEN_MEDIAPIPE_PYTHON" bench/mediapipe_reference.py
stage "cargo test" cargo test --workspace --release
# kamen-animator: the wasm page (prints its gzipped size), then its browser tests in headless
# Chromium against the real relay (avatars load and render, frames move bones, morphs and
# pixels, thesis config, connection loss, 8 avatars; screenshots to docs/screenshots/), and
# hostile files (a 100 000-node chain, a sparse-accessor bomb, image bombs) loading while the
# page keeps answering within its memory budget.
stage "build-web" scripts/build-web.sh
stage "browser tests" bash -c 'cargo build --release -p kamen-relay -p kamen-tracker &&
    node tests/browser/run.mjs && node tests/browser/layout.mjs && node tests/browser/hardening.mjs'
# VRM against @pixiv/three-vrm in the same Chromium: kamen.vrm drawn by both from one snapshot
# (neutral, expressions, head turned: mean colour difference ≤ 8/255, outlines in the same
# places; images to docs/screenshots/vrm-*), springs swinging and settling in the page, and
# compressed glTF decoded by the page (meshopt twins, a Draco copy, a corrupt buffer's line).
stage "VRM browser tests" node tests/browser/vrm.mjs
# A real GRID clip through the real tracker, relay and animator: jaw follows the mouth, lids close
# at the labelled blinks, nothing dropped; prints capture → page latency.
stage "end-to-end" node tests/e2e/run.mjs
# kamen-rig's smoothing floors (jitter ≤ ½ raw, ≤ 1 frame lag); JSON lines.
stage "rig smoothing bench" cargo bench -p kamen-rig --bench rig_smoothing
