#!/usr/bin/env bash
# kamen-relay's fan-out benchmark, side by side with the thesis's design in the same run:
# one publisher at 60 Hz → 1, 10, 100, 1000 subscribers on loopback, 10 s each; latency
# p50/p99, loss, server CPU and peak memory; JSON lines on stdout (also kept in
# bench/results/relay_fanout.jsonl). Extra arguments go to the benchmark, e.g.
#   bench/relay.sh --subscribers 100,1000 --seconds 20 --servers kamen
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh

# The baseline's Python `websockets`, pinned, in a project-local venv.
venv="$KAMEN_DEPS/venv-relay-bench"
if ! cmp -s bench/requirements-relay.txt "$venv/requirements.txt" 2>/dev/null; then
    echo "[bench] creating $venv" >&2
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet -r bench/requirements-relay.txt
    cp bench/requirements-relay.txt "$venv/requirements.txt"
fi

mkdir -p bench/results
# `cargo bench` builds the relay and the load generator optimized (the bench profile is release).
cargo bench --quiet -p kamen-relay --bench relay_fanout -- \
    --python "$venv/bin/python" --thesis-server "$PWD/bench/thesis_server.py" "$@" |
    tee bench/results/relay_fanout.jsonl
