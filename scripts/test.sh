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
stage "cargo clippy" cargo clippy --workspace --all-targets -- -D warnings
stage "cargo test" cargo test --workspace --release
