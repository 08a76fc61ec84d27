#!/usr/bin/env bash
# Creates the Python reference environment (pinned torch + transformers) used by the golden-fixture
# scripts and the Rust-vs-PyTorch tests, with python/training installed editable (the packages
# internvla_training and internvla_ref) with its extra `ray` (the Ray runner of
# `python -m internvla_training eval`). Idempotent: re-running only installs what changed.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${INTERNVLA_VENV:-$root/.venv}"
pkg="$root/python/training"
req="$pkg/requirements.txt"
extras="ray"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
stamp="$venv/.requirements.sha256"
# The pins, the package metadata (the extras' pins) and the extras installed; the package's code
# needs no reinstall (editable).
want="$( (cat "$req" "$pkg/pyproject.toml"; echo "extras=$extras") | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] \
  || ! "$venv/bin/python" -I -c "import internvla_training, ray" 2>/dev/null; then
  # Large wheels (torch is 540 MB) over a flaky link: retry, and resume a cut download instead of
  # failing the run (pip ≥ 25.1, which the upgrade brings).
  net=(--retries 10 --timeout 60)
  "$venv/bin/python" -m pip install -q "${net[@]}" --upgrade pip
  net+=(--resume-retries 20)
  # A cut connection that pip's own resumes cannot mend gets the whole install again, later.
  for attempt in 1 2 3; do
    "$venv/bin/python" -m pip install -q "${net[@]}" -r "$req" && break
    [ "$attempt" = 3 ] && exit 1
    echo "pip install failed (attempt $attempt of 3); retrying in 60 s" >&2
    sleep 60
  done
  # The requirements above are the pins (already met here); the extras bring their own pins and
  # whatever those need.
  "$venv/bin/python" -m pip install -q "${net[@]}" -e "$pkg[$extras]"
  echo "$want" > "$stamp"
fi
echo "python env ready: $venv"
