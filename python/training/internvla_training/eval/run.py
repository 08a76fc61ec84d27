"""`run_eval(config)`: list the episodes, skip those already done, run the rest on the pool, write
summary.json and summary.png, and return (summary, exit status)."""

from __future__ import annotations

import glob
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from typing import Callable
from pathlib import Path

from . import summary as summaries
from .episodes import Outputs, absolute, expand, finished, output_names
from .pool import LocalPool, OnDispatch, RayPool
from .worker import Job

EXIT_OK, EXIT_FAILED, EXIT_ERROR = 0, 1, 2


@dataclass
class EvalConfig:
    bundle: str
    episodes: list[str]
    out: str
    embodiment: str | None = None
    seed: int = 0
    every: int | None = None
    ray: str | None = None          # None: this process; "local": a Ray cluster on this machine; else its address
    workers: int | None = None      # Ray actors (default: the cluster's CPUs / cpus_per_worker)
    cpus_per_worker: int = 1
    progress: bool = True


class Progress:
    """tqdm over episodes on stderr when it is installed, else a counter line per episode."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.done, self.failed, self.enabled = total, 0, 0, enabled
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="episode", desc="eval", file=sys.stderr, dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, ok: bool, resumed: bool = False) -> None:
        self.done += 1
        self.failed += not ok
        if self.bar is not None:
            self.bar.set_postfix(failed=self.failed, refresh=False)
            self.bar.update(1)
        elif self.enabled:
            print(f"eval: {self.done}/{self.total} episodes ({self.failed} failed)", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def remove_stale_temps(outputs: list[Outputs]) -> None:
    """The runtime stages each output as .NAME.tmp-PID and renames it; a worker killed mid-write
    leaves its stage behind. Once every episode is done, those of this run's outputs are stale."""
    for o in outputs:
        for p in o.all():
            for tmp in p.parent.glob(glob.escape(f".{p.name}.tmp-") + "*"):
                tmp.unlink(missing_ok=True)


def file_sha256(path: str | None) -> str | None:
    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


def same_embodiment(previous_summary: Path, embodiment_sha256: str | None) -> bool:
    """Whether outputs in this folder may be reused as far as --embodiment goes: the bundle hash in
    the outputs covers the bundle's own embodiment.toml, not a separate --embodiment file, so the
    previous run's summary.json tells which file it used. No summary (a run killed before the end):
    nothing to compare, reuse."""
    try:
        before = json.loads(previous_summary.read_text())
    except (OSError, ValueError):
        return True
    if before.get("embodiment_sha256") == embodiment_sha256:
        return True
    print(f"eval: {previous_summary} was made with another --embodiment file; running every episode again",
          file=sys.stderr)
    return False


def run_eval(config: EvalConfig, on_dispatch: OnDispatch | None = None,
             on_connect: Callable[[], None] | None = None) -> tuple[dict, int]:
    """on_dispatch(job, worker, pid): after each episode is handed to a worker; on_connect(): once
    connected to Ray (at once without --ray)."""
    start = time.perf_counter()
    out_dir = Path(absolute(Path(config.out)))  # workers may run elsewhere, in another cwd
    episodes, errors = expand(config.episodes)
    names = output_names(episodes)
    outputs = {ep: Outputs.of(out_dir, names[ep]) for ep in episodes}
    embodiment = absolute(Path(config.embodiment)) if config.embodiment else None
    worker_kwargs = {"bundle": absolute(Path(config.bundle)), "embodiment": embodiment,
                     "seed": config.seed, "every": config.every}
    if config.ray is None:
        if on_connect:
            on_connect()
        pool = LocalPool(worker_kwargs)
    else:
        pool = RayPool(config.ray, config.workers, worker_kwargs, config.cpus_per_worker, on_connect=on_connect)
    ready = time.perf_counter()
    done: dict[str, dict] = {}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        bundle_hash = pool.bundle_hash
        embodiment_sha256 = file_sha256(embodiment)
        resume = same_embodiment(out_dir / "summary.json", embodiment_sha256)
        progress = Progress(len(episodes), config.progress)
        todo = []
        for ep in episodes:
            metrics = (finished(ep, outputs[ep], bundle_hash=bundle_hash, seed=config.seed, every=config.every)
                       if resume else None)
            if metrics is None:
                todo.append(Job(ep, str(outputs[ep].mcap)))
                continue
            o = outputs[ep]
            done[ep] = {"out": str(o.mcap), "metrics_path": str(o.metrics), "plot_path": str(o.plot),
                        "resumed": True, "attempts": 0, "timing": None, "metrics": metrics}
            progress.update(True, resumed=True)
        for result in pool.run(todo, on_dispatch):
            ep = result["episode"]
            if result["ok"]:
                done[ep] = {"out": result["out"], "metrics_path": result["metrics_path"],
                            "plot_path": result["plot_path"], "resumed": False, "attempts": result["attempt"],
                            "host": result.get("host"), "pid": result.get("pid"), "timing": result["timing"],
                            "metrics": result["metrics"]}
            else:
                errors[ep] = {**result["error"], "attempts": result["attempt"]}
            progress.update(result["ok"])
        progress.close()
        infos = pool.infos
    finally:
        pool.close()
    remove_stale_temps(list(outputs.values()))
    wall_s = time.perf_counter() - start
    ordered = {ep: done[ep] for ep in episodes if ep in done}
    ordered_errors = {**{a: e for a, e in errors.items() if a not in outputs},
                      **{ep: errors[ep] for ep in episodes if ep in errors}}
    summary = {
        "bundle": worker_kwargs["bundle"], "bundle_hash": bundle_hash, "embodiment": embodiment,
        "embodiment_sha256": embodiment_sha256,
        "seed": config.seed, "every": config.every,
        "runner": {"ray": config.ray, "workers": len(infos), "cpus_per_worker": config.cpus_per_worker,
                   "hosts": sorted({i["host"] for i in infos})},
        "episodes": ordered, "errors": ordered_errors,
        "aggregate": summaries.aggregate(ordered, ordered_errors),
    }
    summary["timing"] = summaries.timing(ordered, wall_s, ready - start, max(i["load_s"] for i in infos))
    summaries.write_json(out_dir / "summary.json", summary)
    summaries.plot(out_dir / "summary.png", summary)
    return summary, EXIT_FAILED if ordered_errors else EXIT_OK
