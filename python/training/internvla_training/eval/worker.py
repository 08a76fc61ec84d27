"""One eval worker: loads the policy once, then replays the episodes it is given, one at a time.

The same class runs in the eval's own process (no --ray) and as a Ray actor (one per worker). Its
`run` never raises for an episode's fault: it returns {"ok": False, "error": {type, message}} and the
eval goes on with the others. A worker that dies (killed, out of memory, a crash in native code)
loses only the episode it was running; the pool gives that episode to another worker.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Job:
    episode: str   # absolute path: what the runtime is given and what the outputs record
    out: str       # the output MCAP (its siblings: .metrics.json, .png)
    attempt: int = 1


def error_of(e: BaseException) -> dict:
    return {"type": type(e).__name__, "message": str(e) or repr(e)}


def chunk_model_seconds(out: Path) -> tuple[float, int]:
    """Sum of the per-chunk `timings_ms.total` in the output's /internvla/chunk (the model's time:
    preprocess, vision, prefix, foresight, the flow steps), and the chunk count."""
    from mcap.reader import make_reader

    total_ms, chunks = 0.0, 0
    with open(out, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/internvla/chunk"]):
            total_ms += float(json.loads(message.data).get("timings_ms", {}).get("total", 0.0))
            chunks += 1
    return total_ms / 1000.0, chunks


class EpisodeWorker:
    """bundle, embodiment: as `internvla infer --bundle --embodiment`; seed, every: as its --seed and
    --every, the same for every episode (so each episode gets the seeds the CLI gives it alone).
    threads: the runtime's thread count in this process (RAYON_NUM_THREADS), set before it first
    computes; None keeps the runtime's default (every core)."""

    def __init__(self, bundle: str, embodiment: str | None = None, seed: int = 0, every: int | None = None,
                 threads: int | None = None):
        if threads:
            os.environ["RAYON_NUM_THREADS"] = str(threads)
        import internvla

        self._internvla = internvla
        self.bundle, self.embodiment, self.seed, self.every = bundle, embodiment, seed, every
        start = time.perf_counter()
        # Loaded once per worker; every episode replays on it (Policy.replay = internvla.replay
        # without loading the bundle again).
        self.policy = internvla.Policy.load(bundle, embodiment=embodiment)
        self.load_s = time.perf_counter() - start

    def info(self) -> dict:
        return {"pid": os.getpid(), "host": socket.gethostname(), "bundle_hash": self.policy.bundle_hash,
                "load_s": self.load_s}

    def _replay(self, job: Job) -> dict:
        return self.policy.replay(job.episode, out=job.out, every=self.every, seed=self.seed)

    def run(self, job: Job) -> dict:
        base = {"episode": job.episode, "attempt": job.attempt, "pid": os.getpid(), "host": socket.gethostname()}
        start = time.perf_counter()
        try:
            report = self._replay(job)
        except BaseException as e:  # noqa: BLE001 - pyo3's PanicException is a BaseException
            if isinstance(e, (KeyboardInterrupt, SystemExit)):
                raise
            return {**base, "ok": False, "error": error_of(e), "seconds": time.perf_counter() - start}
        replay_s = time.perf_counter() - start
        try:
            model_s, chunks = chunk_model_seconds(Path(report["out"]))
        except Exception:  # the timing is a report, not a result
            model_s, chunks = None, None
        timing = {"replay_s": replay_s, "model_s": model_s,
                  "other_s": None if model_s is None else max(replay_s - model_s, 0.0), "chunks": chunks}
        return {**base, "ok": True, "out": str(report["out"]), "metrics_path": str(report["metrics_path"]),
                "plot_path": str(report["plot_path"]), "metrics": report["metrics"], "timing": timing,
                "seconds": replay_s}
