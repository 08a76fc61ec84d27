#!/usr/bin/env bash
# The whole test suite, runnable on a fresh machine: installs what it needs, then runs the Rust tests
# (golden fixtures compared layer by layer) and the Python tests (Rust runtime vs PyTorch/transformers).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
export INTERNVLA_VENV="${INTERNVLA_VENV:-$root/.venv}"

echo "== python reference environment"
scripts/setup-python.sh
export INTERNVLA_PYTHON="$INTERNVLA_VENV/bin/python"

echo "== software Vulkan (Mesa lavapipe) for the wgpu backend's tests"
# The wgpu tests fail without an adapter; lavapipe runs the same WGSL kernels on the CPU.
if [ ! -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || ! ldconfig -p | grep -q libvulkan.so.1; then
  sudo_cmd=""
  [ "$(id -u)" -eq 0 ] || sudo_cmd="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq mesa-vulkan-drivers libvulkan1
fi
# WSI's harmless "XDG_RUNTIME_DIR is invalid" notice otherwise lands in every wgpu test.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

# Every crate's `wgpu` feature is on in the one clippy, the one test build and the module's
# maturin build (test-pybridge.sh), so the workspace is compiled once, with the GPU backend.
echo "== cargo fmt --check, clippy -D warnings"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked --features wgpu -- -D warnings

echo "== cargo test (workspace, with the wgpu backend on lavapipe)"
cargo test --workspace --locked --features wgpu

echo "== python module (pip install ./crates/pybridge into a fresh venv, its tests)"
scripts/test-pybridge.sh

echo "== python tests (Rust CLI and module vs transformers / the PyTorch reference)"
export INTERNVLA_BIN="$root/target/debug/internvla"
# `cargo test --workspace` built it (the CLI's own tests run it); a separate `cargo build -p`
# would resolve features differently and rebuild the model crates.
[ -x "$INTERNVLA_BIN" ] || cargo build -p internvla-cli --locked --features wgpu
"$INTERNVLA_PYTHON" -m pytest python/training/tests -q
