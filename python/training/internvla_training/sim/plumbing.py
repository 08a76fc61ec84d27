"""A bundle for plumbing tests of the planar-arm task: the committed random-weight fixture bundle
(tests/fixtures/policy/tiny_a15_f32) with the arm's statistics added to its stats.json and the
arm's embodiment.toml. Its policy acts at random (success ≈ chance), but every path a trained
demo bundle takes (replay of the episodes, closed loop through `internvla`) runs for real."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from ..data.stats import compute_stats, write_stats
from .episodes import embodiment_toml

REPO_ROOT = Path(__file__).resolve().parents[4]
FIXTURE_BUNDLE = REPO_ROOT / "tests" / "fixtures" / "policy" / "tiny_a15_f32"


def random_weight_bundle(out_dir: str | Path, dataset, source: Path = FIXTURE_BUNDLE) -> Path:
    """Copies `source` to `out_dir` (a new folder) with `compute_stats(dataset)` merged into its
    stats.json and the planar arm's embodiment.toml; returns `out_dir`."""
    out = Path(out_dir)
    if out.exists():
        raise FileExistsError(f"{out} exists; random_weight_bundle writes a new folder")
    shutil.copytree(source, out)
    stats = json.loads((out / "stats.json").read_text())
    stats.update(compute_stats(dataset))
    write_stats(stats, out / "stats.json")
    (out / "embodiment.toml").write_text(embodiment_toml())
    return out
