"""Where the episodes run: `LocalPool` (one EpisodeWorker in this process) or `RayPool` (N Ray actors,
each an EpisodeWorker that loads the policy once and takes the next episode from the driver's queue
when it is free).

Faults in the Ray pool: an actor whose process dies while it runs an episode (killed, out of memory,
its node lost) raises RayActorError for that call; the episode goes back to the front of the queue
for the next free worker (attempt + 1, at most MAX_ATTEMPTS), and Ray restarts the actor
(max_restarts), which rejoins the pool once it answers again. An episode's own fault (a corrupt file,
a map that does not fit) is no worker fault: the worker returns it as an error and stays.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections import deque
from dataclasses import replace
from typing import Callable, Iterable, Iterator

from .worker import EpisodeWorker, Job

MAX_ATTEMPTS = 3         # runs of one episode on workers that died under it, before it is reported failed
MAX_RESTARTS = 8         # per actor
CONNECT_TIMEOUT_S = 5.0  # TCP check of --ray ADDRESS before ray.init (which would wait minutes)
START_TIMEOUT_S = 180.0  # for the actors to load the policy (and for a restarted one to come back)

OnDispatch = Callable[[Job, int, int], None]  # (job, worker index, worker pid), just after it is sent


class EvalSetupError(RuntimeError):
    """The eval cannot start (no Ray, an unreachable cluster, workers that do not come up)."""


class LocalPool:
    kind = "local"

    def __init__(self, worker_kwargs: dict):
        self.worker = EpisodeWorker(**worker_kwargs)
        self.infos = [self.worker.info()]

    @property
    def bundle_hash(self) -> str:
        return self.infos[0]["bundle_hash"]

    def run(self, jobs: Iterable[Job], on_dispatch: OnDispatch | None = None) -> Iterator[dict]:
        for job in jobs:
            if on_dispatch:
                on_dispatch(job, 0, os.getpid())
            yield self.worker.run(job)

    def close(self) -> None:
        pass


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    if address == "auto":
        return
    target = address.split("://", 1)[-1]
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EvalSetupError(f"--ray {address}: expected `local`, `auto`, HOST:PORT (the head's GCS port, "
                             f"6379 by default) or ray://HOST:PORT (Ray Client)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise EvalSetupError(f"--ray {address}: no Ray cluster answers there ({e}; checked for {timeout_s:g} s). "
                             "Start one with `ray start --head` and pass its address, or use --ray local") from None


class RayPool:
    kind = "ray"

    def __init__(self, address: str, workers: int | None, worker_kwargs: dict, cpus_per_worker: int = 1,
                 on_connect: Callable[[], None] | None = None):
        # No usage statistics leave the machine; set before Ray reads it (at import and init).
        os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
        try:
            import ray
        except ImportError as e:
            raise EvalSetupError(f"--ray needs the `ray` package ({e}): "
                                 "pip install -e 'python/training[ray]'") from None
        self.ray = ray
        self.owns_cluster = False
        if not ray.is_initialized():  # else: the caller's connection (a notebook, a test), left open
            if address == "local":
                ray.init(num_cpus=(workers or os.cpu_count() or 1) * cpus_per_worker, include_dashboard=False,
                         logging_level=logging.WARNING)
            else:
                check_reachable(address)
                ray.init(address=address, logging_level=logging.WARNING)
            self.owns_cluster = True
        if on_connect:
            on_connect()
        try:
            if workers is None:
                workers = max(1, int(ray.cluster_resources().get("CPU", 1)) // cpus_per_worker)
            actor = ray.remote(num_cpus=cpus_per_worker, max_restarts=MAX_RESTARTS,
                               max_task_retries=0)(EpisodeWorker)
            kwargs = {**worker_kwargs, "threads": cpus_per_worker}
            self.actors = [actor.remote(**kwargs) for _ in range(workers)]
            try:
                self.infos = ray.get([a.info.remote() for a in self.actors], timeout=START_TIMEOUT_S)
            except ray.exceptions.GetTimeoutError:
                raise EvalSetupError(
                    f"{workers} Ray workers of {cpus_per_worker} CPU did not start within {START_TIMEOUT_S:g} s "
                    f"(cluster resources: {ray.cluster_resources()})") from None
            except ray.exceptions.RayError as e:
                raise EvalSetupError(f"the Ray workers could not load the policy: {e}") from None
        except BaseException:
            self.close()
            raise

    @property
    def bundle_hash(self) -> str:
        return self.infos[0]["bundle_hash"]

    def run(self, jobs: Iterable[Job], on_dispatch: OnDispatch | None = None) -> Iterator[dict]:
        ray = self.ray
        queue = deque(jobs)
        idle = deque(range(len(self.actors)))
        pids = {i: info["pid"] for i, info in enumerate(self.infos)}
        running: dict = {}    # ref → (worker, job)
        restarting: dict = {}  # ref of info() on a restarted actor → (worker, since)
        while queue or running:
            while queue and idle:
                i, job = idle.popleft(), queue.popleft()
                ref = self.actors[i].run.remote(job)
                running[ref] = (i, job)
                if on_dispatch:
                    on_dispatch(job, i, pids[i])
            if not running and not restarting:
                for job in queue:
                    yield failed(job, "RayActorError", "no Ray worker is left to run it")
                return
            waiting = [*running, *restarting]
            done, _ = ray.wait(waiting, num_returns=1, timeout=None if running else START_TIMEOUT_S)
            if not done:  # only restarts were pending, and none came back
                for job in queue:
                    yield failed(job, "RayActorError", f"no Ray worker came back within {START_TIMEOUT_S:g} s")
                return
            ref = done[0]
            if ref in restarting:
                i, _ = restarting.pop(ref)
                try:
                    pids[i] = ray.get(ref)["pid"]
                    idle.append(i)
                except ray.exceptions.RayError:
                    pass  # this actor is gone for good; the others go on
                continue
            i, job = running.pop(ref)
            try:
                result = ray.get(ref)
                idle.append(i)
            except ray.exceptions.RayTaskError as e:  # raised inside the actor, outside the episode's replay
                result = failed(job, "RayTaskError", str(e))
                idle.append(i)
            except ray.exceptions.RayError as e:  # the worker died under this episode
                restarting[self.actors[i].info.remote()] = (i, time.monotonic())
                if job.attempt < MAX_ATTEMPTS:
                    queue.appendleft(replace(job, attempt=job.attempt + 1))
                    continue
                result = failed(job, type(e).__name__,
                                f"the worker died on each of {job.attempt} attempts at this episode; last: {e}")
            yield result

    def close(self) -> None:
        if self.owns_cluster and self.ray.is_initialized():
            self.ray.shutdown()
        self.owns_cluster = False


def failed(job: Job, kind: str, message: str) -> dict:
    return {"episode": job.episode, "attempt": job.attempt, "ok": False, "error": {"type": kind, "message": message}}
