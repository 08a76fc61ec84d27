"""Fixtures of the pybridge suite. It runs against the *installed* `internvla` package (site-packages),
never the source tree: scripts/test-pybridge.sh pip-installs ./crates/pybridge into a fresh venv and
runs `pytest crates/pybridge/tests` from a temporary directory."""

from __future__ import annotations

import pytest

from _support import POLICY_CASES, Golden


@pytest.fixture(scope="session")
def internvla():
    import internvla as module

    return module


@pytest.fixture(scope="session")
def goldens() -> dict[str, Golden]:
    return {name: Golden.open(name) for name in POLICY_CASES}


@pytest.fixture(scope="session")
def policies(internvla, goldens):
    """One policy per committed bundle, loaded with the time schedule its golden was made with."""
    return {name: internvla.Policy.load(g.bundle, schedule=g.schedule) for name, g in goldens.items()}
