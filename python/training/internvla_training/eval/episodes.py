"""Which episodes an eval runs, where each one's outputs go, and whether a previous run already did it.

- `expand(args)`: the episode arguments (files, directories, globs) → absolute episode paths, in
  argument order, duplicates dropped, plus one error per argument that gives no episode (a glob that
  matches nothing, a directory with no episode in it). A path that does not exist stays an episode:
  the runtime reports it (`AssetNotFoundError`) like any other episode's fault.
- `output_names(episodes)`: `STEM` per episode (outputs `STEM.internvla.mcap`, `.metrics.json`,
  `.png`, as `internvla infer` names them); stems that two episodes share get their parent folder's
  name in front (`PARENT__STEM`), or a short hash of the path where that is not enough.
- `finished(job, ...)`: the metrics of a previous run's outputs when all three exist and the output
  MCAP's `internvla` metadata record says they came from this episode, this bundle (`bundle_hash`),
  this seed (and this `every` when one was given); None otherwise.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

GLOB_CHARS = set("*?[")
OUTPUT_MARK = ".internvla."  # our own outputs are never episodes (as in the CLI's batch mode)


@dataclass(frozen=True)
class Outputs:
    """The three files `internvla infer --out MCAP` writes for one episode."""

    mcap: Path
    metrics: Path
    plot: Path

    @staticmethod
    def of(out_dir: Path, stem: str) -> "Outputs":
        base = out_dir / f"{stem}.internvla"
        return Outputs(Path(f"{base}.mcap"), Path(f"{base}.metrics.json"), Path(f"{base}.png"))

    def all(self) -> tuple[Path, Path, Path]:
        return self.mcap, self.metrics, self.plot


def is_rosbag2(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def in_directory(folder: Path) -> list[Path]:
    """The episodes directly in `folder`: its `.mcap` files and rosbag2 directories, sorted."""
    found = []
    for p in sorted(folder.iterdir()):
        if OUTPUT_MARK in p.name:
            continue
        if (p.is_file() and p.suffix == ".mcap") or is_rosbag2(p):
            found.append(p)
    return found


def absolute(path: Path) -> str:
    # Absolute, normalised, symlinks kept: the string every worker is given and the outputs record.
    return os.path.abspath(os.path.expanduser(str(path)))


def expand(args: list[str]) -> tuple[list[str], dict[str, dict]]:
    episodes: list[str] = []
    errors: dict[str, dict] = {}
    seen: set[str] = set()

    def add(path: Path) -> None:
        key = absolute(path)
        if key not in seen:
            seen.add(key)
            episodes.append(key)

    def one(path: Path, arg: str) -> None:
        if path.is_dir() and not is_rosbag2(path):
            inside = in_directory(path)
            if not inside:
                errors[arg] = {"type": "InputError",
                               "message": f"{path}: no .mcap files or rosbag2 directories in this directory"}
            for p in inside:
                add(p)
        else:
            add(path)  # a file, a bag, or a path that does not exist (reported by the runtime)

    for arg in args:
        path = Path(os.path.expanduser(arg))
        if path.exists() or not (GLOB_CHARS & set(arg)):
            one(path, arg)
            continue
        matches = sorted(glob.glob(os.path.expanduser(arg), recursive=True))
        matches = [m for m in matches if OUTPUT_MARK not in Path(m).name]
        if not matches:
            errors[arg] = {"type": "InputError", "message": f"{arg}: the glob matches no file or directory"}
        for m in matches:
            one(Path(m), arg)
    return episodes, errors


def output_names(episodes: list[str]) -> dict[str, str]:
    by_stem: dict[str, list[str]] = defaultdict(list)
    for ep in episodes:
        by_stem[Path(ep).stem or "episode"].append(ep)
    names: dict[str, str] = {}
    for stem, group in by_stem.items():
        if len(group) == 1:
            names[group[0]] = stem
            continue
        with_parent = {ep: f"{Path(ep).parent.name}__{stem}" for ep in group}
        if len(set(with_parent.values())) == len(group):
            names.update(with_parent)
        else:
            names.update({ep: f"{stem}-{hashlib.sha256(ep.encode()).hexdigest()[:8]}" for ep in group})
    # A prefixed name may still meet another episode's plain stem: hash whatever collides.
    counts: dict[str, int] = defaultdict(int)
    for n in names.values():
        counts[n] += 1
    for ep, n in names.items():
        if counts[n] > 1:
            names[ep] = f"{n}-{hashlib.sha256(ep.encode()).hexdigest()[:8]}"
    return names


def internvla_metadata(mcap_path: Path) -> dict[str, str]:
    """The output MCAP's `internvla` metadata record (bundle_hash, embodiment, runtime_version,
    episode, every, seed), read with the Python mcap reader; {} when there is none."""
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "internvla":
                return dict(record.metadata)
    return {}


def finished(episode: str, outputs: Outputs, *, bundle_hash: str, seed: int, every: int | None) -> dict | None:
    if not all(p.is_file() for p in outputs.all()):
        return None
    try:
        meta = internvla_metadata(outputs.mcap)
        metrics = json.loads(outputs.metrics.read_text())
    except Exception:  # a truncated or foreign file: run the episode again
        return None
    want = {"bundle_hash": bundle_hash, "episode": episode, "seed": str(seed)}
    if every is not None:
        want["every"] = str(every)
    if any(meta.get(k) != v for k, v in want.items()):
        return None
    return metrics
