#!/usr/bin/env bash
# Creates the Python reference environment (pinned torch + transformers) used by the golden-fixture
# scripts and the Rust-vs-PyTorch tests, with python/training installed editable (the packages
# internvla_training and internvla_ref). Idempotent: re-running only installs what changed.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${INTERNVLA_VENV:-$root/.venv}"
pkg="$root/python/training"
req="$pkg/requirements.txt"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
stamp="$venv/.requirements.sha256"
# The pins and the package metadata; the package's code needs no reinstall (editable).
want="$(cat "$req" "$pkg/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] \
  || ! "$venv/bin/python" -I -c "import internvla_training" 2>/dev/null; then
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -r "$req"
  # --no-deps: the requirements above are the pins.
  "$venv/bin/python" -m pip install -q --no-deps -e "$pkg"
  echo "$want" > "$stamp"
fi
echo "python env ready: $venv"
