#!/usr/bin/env bash
# The README's first command: sets the machine up, builds kamen in release mode, starts the relay
# (serving the animator and the default avatar) and the tracker, and prints the URL to open.
# Ctrl-C stops everything.
#
#   scripts/demo.sh              track camera 0
#   scripts/demo.sh VIDEO        track a video file instead (looped), like the thesis's [mode]
#   scripts/demo.sh --lan [...]  also let phones and other computers on the LAN open the page
#   scripts/demo.sh --cluster N [...]  a local nats-server and N relays sharing the channel
#                                (ports KAMEN_PORT, KAMEN_PORT+1, ...): open the page on any
#
# Without a camera (and without VIDEO) the relay plays kamen's generated idle animation, so the
# page is alive anyway. KAMEN_PORT (default 8765) picks the port.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh

bind=127.0.0.1
relays=1
while [[ $# -gt 0 ]]; do
    case $1 in
        --lan) bind=0.0.0.0 ;;
        --cluster)
            relays=${2:-}
            if ! [[ "$relays" =~ ^[1-9][0-9]?$ ]]; then
                echo "demo: --cluster takes a number of relays, 1 to 99" >&2
                exit 1
            fi
            shift
            ;;
        *) break ;;
    esac
    shift
done
video=${1:-}
if [[ -n "$video" && ! -f "$video" ]]; then
    echo "demo: $video: no such file (give a video file, or nothing for camera 0)" >&2
    exit 1
fi
port=${KAMEN_PORT:-8765}

if ((relays > 1)); then scripts/setup.sh --cluster; else scripts/setup.sh; fi
echo "[demo] building kamen (release)"
cargo build --release --quiet -p kamen-relay -p kamen-tracker
scripts/build-web.sh
bin=${CARGO_TARGET_DIR:-target}/release

# One token, known to both programs, so nobody else on the network can publish.
KAMEN_TOKEN=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')
export KAMEN_TOKEN

relay_pids=()
stop() {
    local status=$?
    trap - INT TERM EXIT
    # The tracker first (SIGINT: it closes its websocket properly), then the relay (SIGTERM: it
    # closes every animator's connection).
    if [[ -n "${tracker_pid:-}" ]] && kill -INT "$tracker_pid" 2>/dev/null; then
        wait "$tracker_pid" 2>/dev/null || true
    fi
    for pid in "${relay_pids[@]}"; do
        if kill -TERM "$pid" 2>/dev/null; then wait "$pid" 2>/dev/null || true; fi
    done
    if [[ -n "${nats_pid:-}" ]] && kill -TERM "$nats_pid" 2>/dev/null; then
        wait "$nats_pid" 2>/dev/null || true
    fi
    [[ -n "${nats_dir:-}" ]] && rm -rf "$nats_dir"
    echo "[demo] stopped"
    exit "$status"
}
trap stop EXIT
# Ctrl-C is the normal way to stop the demo.
trap 'exit 0' INT TERM

# Each program in its own session: a Ctrl-C at the terminal reaches only this script, which stops
# them in order (a signal straight from the terminal, then ours, would be the tracker's second
# Ctrl-C, which quits without closing its websocket).
cluster_args=()
if ((relays > 1)); then
    # One NATS with JetStream for the relays to share the channel, on a port it picks.
    nats_dir=$(mktemp -d)
    setsid nats-server -a 127.0.0.1 -p -1 -js -sd "$nats_dir/store" --ports_file_dir "$nats_dir" \
        -l "$nats_dir/nats.log" &
    nats_pid=$!
    for _ in $(seq 100); do
        nats_url=$(grep -o 'nats://[^"]*' "$nats_dir"/*.ports 2>/dev/null | head -1) && break
        kill -0 "$nats_pid" 2>/dev/null || { echo "demo: nats-server did not start" >&2; exit 1; }
        sleep 0.1
    done
    [[ -n "${nats_url:-}" ]] || { echo "demo: nats-server did not start" >&2; exit 1; }
    echo "[demo] nats-server at $nats_url"
    cluster_args=(--nats "$nats_url")
fi
for ((i = 0; i < relays; i++)); do
    relay_port=$((port + i))
    setsid "$bin/kamen-relay" --bind "$bind" --port "$relay_port" "${cluster_args[@]}" &
    relay_pids+=($!)
    for _ in $(seq 100); do
        (exec 3<>"/dev/tcp/127.0.0.1/$relay_port") 2>/dev/null && break
        kill -0 "${relay_pids[-1]}" 2>/dev/null || exit 1 # the relay said why
        sleep 0.1
    done
done

start_tracker() {
    setsid "$bin/kamen-tracker" "$@" --relay "ws://127.0.0.1:$port" &
    tracker_pid=$!
}
start_idle() {
    echo "[demo] playing kamen's generated idle animation instead"
    start_tracker --idle
}

if [[ -n "$video" ]]; then
    start_tracker "$video" --loop
elif compgen -G "/dev/video*" >/dev/null; then
    start_tracker 0
else
    echo "[demo] no camera found (no /dev/video* device)"
    start_idle
fi

echo
echo "[demo] open http://127.0.0.1:$port/ in a browser (Ctrl-C here stops kamen)"
for ((i = 1; i < relays; i++)); do
    echo "[demo]   or on relay $((i + 1)) of the cluster: http://127.0.0.1:$((port + i))/"
done
echo "[demo] OBS browser source: http://127.0.0.1:$port/?background=transparent&gui=0"
echo

# Runs until Ctrl-C, or until the tracker ends (q in its preview). If the camera cannot be used
# after all, the idle animation keeps the page alive.
idle=0
[[ -z "$video" ]] && ! compgen -G "/dev/video*" >/dev/null && idle=1
while true; do
    status=0
    wait -n "${relay_pids[@]}" "$tracker_pid" || status=$?
    for pid in "${relay_pids[@]}"; do
        if ! kill -0 "$pid" 2>/dev/null; then
            echo "[demo] a relay stopped (status $status)" >&2
            exit 1
        fi
    done
    if ((status != 0 && !idle)) && [[ -z "$video" ]]; then
        echo "[demo] the camera could not be used"
        idle=1
        start_idle
        continue
    fi
    exit "$status"
done
