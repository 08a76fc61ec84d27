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

echo "== cargo fmt --check, clippy -D warnings"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== cargo test (workspace)"
cargo test --workspace --locked

echo "== python module (pip install ./crates/pybridge into a fresh venv, its tests)"
scripts/test-pybridge.sh

echo "== python tests (Rust CLI and module vs transformers / the PyTorch reference)"
export INTERNVLA_BIN="$root/target/debug/internvla"
# `cargo test --workspace` built it (the CLI's own tests run it); a separate `cargo build -p`
# would resolve features differently and rebuild the model crates.
[ -x "$INTERNVLA_BIN" ] || cargo build -p internvla-cli --locked
"$INTERNVLA_PYTHON" -m pytest python/training/tests -q
