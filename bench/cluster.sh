#!/usr/bin/env bash
# kamen-relay as a cluster: one publisher at 60 Hz on relay A, N = 300, 1500, 3000 subscribers
# spread over 1, 2 and 3 relays joined through a local nats-server, and the same N on one relay
# without NATS, in the same run; per relay latency p50/p90/p99, loss, order, CPU and memory, the
# latency the NATS hop adds, a stall probe. JSON lines on stdout (also kept in
# bench/results/relay_cluster.jsonl). Extra arguments go to the benchmark, e.g.
#   bench/cluster.sh --subscribers 300 --relays 0,3 --seconds 20 --client-threads 2
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/env.sh
source scripts/env.sh
scripts/setup.sh --cluster >&2

mkdir -p bench/results
# `cargo bench` builds the relay and the load generator optimized (the bench profile is release).
cargo bench --quiet -p kamen-relay --bench relay_cluster -- "$@" |
    tee bench/results/relay_cluster.jsonl
