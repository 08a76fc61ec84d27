"""Gives the CLI tests the built binary. The references they compare with come from the installed
packages `internvla_training` and `internvla_ref` (`pip install -e python/training`)."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def internvla_bin() -> str:
    path = os.environ.get("INTERNVLA_BIN")
    if not path:
        pytest.skip("INTERNVLA_BIN is not set (path to the built `internvla` binary; scripts/test.sh sets it)")
    assert Path(path).is_file(), f"INTERNVLA_BIN={path} does not exist; build it with `cargo build -p internvla-cli`"
    return path
