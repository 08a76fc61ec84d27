"""Makes the helpers in python/training (e.g. qwen35_tiny) importable from the tests, and gives
the CLI tests the built binary."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@pytest.fixture(scope="module")
def internvla_bin() -> str:
    path = os.environ.get("INTERNVLA_BIN")
    if not path:
        pytest.skip("INTERNVLA_BIN is not set (path to the built `internvla` binary; scripts/test.sh sets it)")
    assert Path(path).is_file(), f"INTERNVLA_BIN={path} does not exist; build it with `cargo build -p internvla-cli`"
    return path
