#!/usr/bin/env bash
# Builds the web explorer (the GUI for wasm32-unknown-unknown, ui/web) into target/web/:
# index.html, lcsd_web.js and lcsd_web_bg.wasm. `lcsd serve` serves it with sample_data/.
#
# Needs the wasm32 target and wasm-bindgen-cli at exactly the wasm-bindgen version in Cargo.lock:
#   rustup target add wasm32-unknown-unknown
#   cargo install wasm-bindgen-cli --version "$(tools/build_web.sh --wasm-bindgen-version)"
# Exits 3 (after saying what is missing) where they cannot be had, so CI can skip the web build.
set -euo pipefail
cd "$(dirname "$0")/.."

want=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/"/, "", $3); print $3; exit }' Cargo.lock)
if [ "${1:-}" = "--wasm-bindgen-version" ]; then
  echo "$want"
  exit 0
fi
if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  echo "build_web: the wasm32-unknown-unknown target is not installed (rustup target add wasm32-unknown-unknown)" >&2
  exit 3
fi
have=$(wasm-bindgen --version 2>/dev/null | awk '{ print $2 }' || true)
if [ "$have" != "$want" ]; then
  echo "build_web: needs wasm-bindgen-cli $want (found: ${have:-none}): cargo install wasm-bindgen-cli --version $want" >&2
  exit 3
fi

profile=${PROFILE:-release}
# wasm SIMD for the model's matrix products (gemm's simd128 kernels, see ui/web/Cargo.toml).
export CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUSTFLAGS="${CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUSTFLAGS:--C target-feature=+simd128}"
cargo build --locked -p lcsd-web --target wasm32-unknown-unknown --profile "$profile"
dir=$profile
[ "$profile" = dev ] && dir=debug
out=target/web
rm -rf "$out"
mkdir -p "$out"
# Cargo's output is under CARGO_TARGET_DIR when it is set (CI keeps it outside the clone).
wasm-bindgen --target web --no-typescript --out-dir "$out" \
  "${CARGO_TARGET_DIR:-target}/wasm32-unknown-unknown/$dir/lcsd_web.wasm"
cp ui/web/index.html "$out/"
ls -l "$out"
echo "build_web: done; serve it with: lcsd serve   (then open http://127.0.0.1:8080/)"
