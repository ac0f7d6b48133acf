#!/usr/bin/env bash
# Builds kamen-animator for the browser: Rust → wasm32 (release) → wasm-bindgen --target web,
# plus the page from animator-web/www, into animator-web/dist (what kamen-relay serves).
# No wasm-opt: Debian's binaryen breaks wasm-bindgen's output. Prints the .wasm size gzipped.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh

cargo build --release --target wasm32-unknown-unknown -p kamen-animator
target_dir=$(cargo metadata --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
wasm="$target_dir/wasm32-unknown-unknown/release/kamen_animator.wasm"
out=animator-web/dist
rm -rf "$out"
mkdir -p "$out"
wasm-bindgen --target web --no-typescript --out-dir "$out" "$wasm"
cp animator-web/www/* "$out"/
# The official decoders of compressed glTF, which the loader worker imports when a file needs
# them (installed by scripts/setup.sh from animator-web/decoders).
decoders=animator-web/decoders/node_modules
[[ -f $decoders/meshoptimizer/meshopt_decoder.mjs && -f $decoders/draco3dgltf/draco_decoder_gltf.wasm ]] ||
    { echo "build-web: $decoders is missing: run scripts/setup.sh" >&2; exit 1; }
mkdir -p "$out/vendor"
cp "$decoders/meshoptimizer/meshopt_decoder.mjs" "$decoders/draco3dgltf/draco_decoder_gltf_nodejs.js" \
    "$decoders/draco3dgltf/draco_decoder_gltf.wasm" "$out/vendor/"
bytes=$(stat -c %s "$out/kamen_animator_bg.wasm")
gzipped=$(gzip -9 -c "$out/kamen_animator_bg.wasm" | wc -c)
vendor_gzipped=$(cat "$out"/vendor/* | gzip -9 -c | wc -c)
awk -v out="$out" -v b="$bytes" -v g="$gzipped" -v v="$vendor_gzipped" 'BEGIN {
    printf "kamen-animator: %s/kamen_animator_bg.wasm %.2f MB, %.2f MB gzipped (aim: at most 3 MB); compressed-glTF decoders (vendor/, loaded only for such files) %.2f MB gzipped\n",
        out, b / 1048576, g / 1048576, v / 1048576 }'
