"""One policy shared by Python threads: concurrent calls give the bytes of sequential ones with the same
seeds, and the GIL is released while the model runs (a pure-Python thread keeps running)."""

from __future__ import annotations

import random
import threading
import time

import pytest

CASE = "tiny_a15_bf16"  # two views: the longer call of the two bundles
THREADS, CALLS = 4, 3


def seed_of(thread: int, call: int) -> int:
    return 1000 + 10 * thread + call


def test_threads_give_the_sequential_results(policies, goldens):
    g, policy = goldens[CASE], policies[CASE]
    sequential = {(t, c): policy.infer(*g.observation(), seed=seed_of(t, c)).actions.tobytes()
                  for t in range(THREADS) for c in range(CALLS)}
    results, errors = {}, []
    start = threading.Barrier(THREADS)

    def worker(t: int) -> None:
        try:
            start.wait()
            for c in range(CALLS):
                results[(t, c)] = policy.infer(*g.observation(), seed=seed_of(t, c)).actions.tobytes()
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(THREADS)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=120)
    assert not errors, errors
    assert set(results) == set(sequential)
    different = [key for key in sequential if results[key] != sequential[key]]
    assert not different, f"threaded calls differ from sequential ones for (thread, call) {different}"


def stamps_inside(call, tries: int = 10) -> list[int]:
    """Runs `call` while a counter thread stamps the time every 256 iterations; returns, per try, how
    many stamps fell in the middle half of the call (a call that holds the GIL leaves none there)."""
    stamps: list[float] = []
    stop = threading.Event()

    def counter() -> None:
        n = 0
        while not stop.is_set():
            n += 1
            if n % 256 == 0:
                stamps.append(time.perf_counter())

    th = threading.Thread(target=counter, daemon=True)
    th.start()
    time.sleep(0.02)
    inside = []
    try:
        # Several tries, stopping at the first that sees a stamp: `prepare` takes a few ms, and on 2
        # busy cores the counter thread can miss that window a few times in a row (seen in CI with
        # two trainings beside it: [0, 0, 0] at 3 tries).
        for _ in range(tries):
            t0 = time.perf_counter()
            call()
            t1 = time.perf_counter()
            lo, hi = t0 + 0.25 * (t1 - t0), t0 + 0.75 * (t1 - t0)
            inside.append(sum(lo < s < hi for s in list(stamps)))
            if inside[-1] > 0:
                break
    finally:
        stop.set()
        th.join()
    return inside


def test_the_gil_probe_sees_a_call_that_holds_the_gil():
    values = list(range(400_000))
    random.Random(0).shuffle(values)
    inside = stamps_inside(lambda: sorted(values), tries=2)  # C code that never lets the GIL go
    assert inside == [0, 0], f"the probe saw a counter run during a GIL-holding call: {inside}"


@pytest.mark.parametrize("method", ["infer", "taps", "prepare"])
def test_gil_is_released_during_the_call(policies, goldens, method):
    g, policy = goldens[CASE], policies[CASE]
    kwargs = {} if method == "prepare" else {"seed": 1}
    inside = stamps_inside(lambda: getattr(policy, method)(*g.observation(), **kwargs))
    assert inside[-1] > 0, f"the counter did not advance during {method} (stamps inside per try: {inside})"
