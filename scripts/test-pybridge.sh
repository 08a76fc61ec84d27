#!/usr/bin/env bash
# The Python module as a user gets it: `pip install ./crates/pybridge` into a fresh venv (maturin
# from PyPI through pip's build isolation, the workspace's target dir), then its pytest suite run
# against the installed package, from outside the source tree.
# INTERNVLA_PIP_PROFILE=release builds the optimised wheel a user gets; CI uses the dev profile,
# whose dependencies are already optimised and built by `cargo test`.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${INTERNVLA_MODULE_VENV:-$root/.venv-module}"
profile="${INTERNVLA_PIP_PROFILE:-dev}"
# The same features as test.sh's `cargo test --features wgpu`, so the module reuses its artifacts.
features="${INTERNVLA_PIP_FEATURES:-wgpu}"
# Built with wgpu, its tests must run (crates/pybridge/tests/test_wgpu.py), not skip.
case ",$features," in *,wgpu,*) export INTERNVLA_WGPU_TESTS=require ;; esac
python3 -m venv --clear "$venv"
net=(--retries 10 --timeout 60)
"$venv/bin/python" -m pip install -q "${net[@]}" --upgrade pip
"$venv/bin/python" -m pip install -q "${net[@]}" --resume-retries 20 numpy==2.4.6 pytest==9.2.0 pillow==13.0.0 iceoryx2==0.10.0
MATURIN_PEP517_ARGS="--profile $profile --features $features" "$venv/bin/python" -m pip install -q "$root/crates/pybridge"
# The reference environment gets the same module, for `python -m internvla_training validate`.
if [ -x "${INTERNVLA_PYTHON:-}" ]; then
  MATURIN_PEP517_ARGS="--profile $profile --features $features" "$INTERNVLA_PYTHON" -m pip install -q "$root/crates/pybridge"
fi
# The service tests run `internvla serve`: the CLI `cargo test --workspace` built.
export INTERNVLA_BIN="${INTERNVLA_BIN:-$root/target/debug/internvla}"
[ -x "$INTERNVLA_BIN" ] || cargo build -p internvla-cli --locked --features wgpu
cd "$(mktemp -d)"
"$venv/bin/python" -c "import internvla, sys; assert 'site-packages' in internvla.__file__, internvla.__file__; print('internvla', internvla.__version__, 'from', internvla.__file__)"
"$venv/bin/python" -m pytest "$root/crates/pybridge/tests" -q
