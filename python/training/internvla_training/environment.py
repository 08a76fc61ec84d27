"""The pinned reference environment: the package versions of requirements.txt (the pin file),
deterministic torch settings, and the repository paths the fixture generators write to.

The package is meant to be installed editable from the repository (`pip install -e python/training`,
as scripts/setup-python.sh does), so these paths are those of the source tree.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import torch

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # python/training
REPO_ROOT = PACKAGE_ROOT.parents[1]
FIXTURES = REPO_ROOT / "tests" / "fixtures"
REQUIREMENTS = PACKAGE_ROOT / "requirements.txt"


def _read_pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.strip().lower()] = version.strip()
    return pins


PINNED = _read_pins(REQUIREMENTS)  # distribution name → version


def installed_version(name: str) -> str:
    """The installed version of a distribution, without a local tag (torch 2.15.0+cu132 → 2.15.0)."""
    return importlib.metadata.version(name).split("+")[0]


def check_versions() -> None:
    """Golden numbers are only meaningful for the pinned stack: fails unless every pin is installed."""
    bad = {name: (installed_version(name), want) for name, want in PINNED.items() if installed_version(name) != want}
    assert not bad, f"unpinned versions (found, pinned): {bad}"


def configure_torch() -> None:
    """Single-threaded deterministic CPU math, so reruns give identical bytes on one machine."""
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
