"""`python -m internvla_training eval`: many episodes through `internvla.replay`, in one process or on a
local Ray cluster (`--ray local`, started and stopped by the eval), with a summary.

What is checked:
- sequential and `--ray local --workers 2` (--every 10: several chunks, seeds S + k) give the same
  per-episode outputs ("comparable": every byte
  of the output MCAP's messages and metadata and of the metrics, except the measured wall times, i.e.
  /internvla/chunk's `timings_ms` and the metrics' `latency_ms`), the same names, and a summary whose
  aggregate is the observation-weighted mean; both workers take episodes; the outputs are those of
  `internvla infer EPISODE --out …` alone (when $INTERNVLA_BIN is set);
- bad input, one test each: a path that does not exist, a glob that matches nothing, an episode
  lacking the mapped camera topic, a corrupt file — the others still run, the error is in
  summary.json under the episode (or argument), the exit status is 1; an unreachable Ray address
  fails within seconds with exit status 2 and writes nothing;
- a Ray worker killed (SIGKILL) while it runs an episode: that episode runs again elsewhere and every
  episode is in the summary exactly once, its outputs those of a sequential run;
- resume: a rerun skips the episodes whose outputs exist with this bundle_hash and seed; another seed
  or another bundle runs them again; a missing output file runs that episode again.

The module `internvla` (with `replay`) and `ray` are needed: outside CI the tests skip without them;
with CI=true they fail instead, so CI cannot pass by skipping. Nothing leaves the machine: the local
Ray cluster has no dashboard and no usage statistics.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from PIL import Image

from internvla_training.episodes import write_ros2_episode
from internvla_training.episodes import fixture as fx
from internvla_training.episodes.episode import T0_NS
from internvla_training.episodes.readback import read_mcap


def _need(module: str, check=lambda m: None) -> None:
    try:
        m = __import__(module)
        check(m)
    except (ImportError, AttributeError) as e:
        reason = f"`{module}` is not usable in {sys.executable} ({e}); scripts/setup-python.sh and " \
                 f"scripts/test-pybridge.sh install it"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true: {reason}", pytrace=False)
        pytest.skip(reason, allow_module_level=True)


_need("internvla", lambda m: m.replay)
os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

from internvla_training.eval import EvalConfig, main, run_eval  # noqa: E402

BUNDLE = fx.BUNDLE
FIXTURE_EPISODE = fx.FIXTURE_DIR / "episode.mcap"
EMBODIMENT = fx.FIXTURE_DIR / "embodiment.toml"
SEED = 4242
EVERY = 10  # several chunks per episode (seeds S, S+1, …) in the sequential-vs-Ray comparison
TIMEOUT_S = 300
HOUR_NS = 3_600 * 10**9


def need_ray() -> None:
    _need("ray")


# ------------------------------------------------------------------------------------------ helpers

def comparable(out: Path) -> dict:
    """Everything of one episode's outputs but the measured wall times."""
    read = read_mcap(out)
    chunks = sorted(({k: v for k, v in m.decoded.items() if k != "timings_ms"} for m in read.topic("/internvla/chunk")),
                    key=lambda c: c["observation_stamp_ns"])
    metrics_path = out.with_name(out.name.removesuffix(".mcap") + ".metrics.json")
    metrics = {k: v for k, v in json.loads(metrics_path.read_text()).items() if k != "latency_ms"}
    channels = {t: [m.data for m in read.topic(t)] for t in read.topics() if t != "/internvla/chunk"}
    return dict(chunks=chunks, metrics=metrics, channels=channels, metadata=read.metadata)


def same_outputs(a: Path, b: Path, what: str) -> None:
    ca, cb = comparable(a), comparable(b)
    for key in ca:
        assert ca[key] == cb[key], f"{what}: {a.name} differs in {key}"


def listing(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def outputs_of(stem: str) -> set[str]:
    return {f"{stem}.internvla.mcap", f"{stem}.internvla.metrics.json", f"{stem}.internvla.png"}


def common(out: Path, *extra) -> list[str]:
    return ["--bundle", str(BUNDLE), "--embodiment", str(EMBODIMENT), "--out", str(out), "--seed", str(SEED),
            *map(str, extra)]


def eval_in_process(episodes: list, out: Path, *extra) -> tuple[int, dict]:
    status = main([*common(out, *extra), "--episodes", *map(str, episodes)])
    return status, json.loads((out / "summary.json").read_text())


def eval_cli(episodes: list, out: Path, *extra, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    args = [sys.executable, "-m", "internvla_training", "eval", *common(out, *extra), "--episodes",
            *map(str, episodes)]
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def write_episode(path: Path, frames: int, seed: int, hours: int) -> Path:
    return write_ros2_episode(path, fx.fixture_episode(frames=frames, seed=seed, t0_ns=T0_NS + hours * HOUR_NS),
                              layout=fx.LAYOUT)


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> list[Path]:
    """The fixture episode and three smaller ones like it (other seeds, lengths and start times)."""
    folder = tmp_path_factory.mktemp("episodes")
    shutil.copy(FIXTURE_EPISODE, folder / "ep_0.mcap")
    for k, frames in ((1, 20), (2, 30), (3, 12)):
        write_episode(folder / f"ep_{k}.mcap", frames, seed=k, hours=k)
    return sorted(folder.glob("ep_*.mcap"))


@pytest.fixture(scope="module")
def sequential(episodes, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("sequential")
    status, summary = eval_in_process([episodes[0].parent], out, "--every", EVERY)
    return dict(status=status, summary=summary, out=out)


# ----------------------------------------------------------------------------- sequential and Ray

def test_sequential_summary(sequential, episodes):
    assert sequential["status"] == 0, sequential["summary"]["errors"]
    summary, out = sequential["summary"], sequential["out"]
    keys = [str(p) for p in episodes]
    assert list(summary["episodes"]) == keys, "summary.json's episodes are not keyed by the episode paths in order"
    assert summary["errors"] == {}
    want = set().union(*(outputs_of(p.stem) for p in episodes)) | {"summary.json", "summary.png"}
    assert listing(out) == want, sorted(listing(out) ^ want)
    metrics = [json.loads((out / f"{p.stem}.internvla.metrics.json").read_text()) for p in episodes]
    for key, m in zip(keys, metrics, strict=True):
        assert summary["episodes"][key]["metrics"] == m
        assert summary["episodes"][key]["attempts"] == 1 and not summary["episodes"][key]["resumed"]
    weights = [m["observations"] for m in metrics]
    assert weights == [40, 20, 30, 12]
    agg = summary["aggregate"]
    assert agg["observations"] == sum(weights) and agg["episodes"] == 4 and agg["failed"] == 0
    for key in ("mse", "mae", "mse_mean_predictor", "first_action_mse"):
        want_v = sum(m[key] * w for m, w in zip(metrics, weights)) / sum(weights)
        assert agg[key] == pytest.approx(want_v, rel=1e-12), key
    assert agg["chunks"] == sum(m["chunks"] for m in metrics) == 4 + 2 + 3 + 2
    assert summary["bundle_hash"] == read_mcap(out / "ep_0.internvla.mcap").metadata["internvla"]["bundle_hash"]
    for p, n in zip(episodes, (4, 2, 3, 2), strict=True):  # each episode's chunk k gets the seed S + k
        seeds = [c["seed"] for c in comparable(out / f"{p.stem}.internvla.mcap")["chunks"]]
        assert seeds == [SEED + k for k in range(n)], f"{p.name}: chunk seeds {seeds}"
    t = summary["timing"]
    assert t["episodes_run"] == 4 and t["replay_s"] > 0 and 0 < t["model_s"] <= t["replay_s"]
    img = Image.open(out / "summary.png")
    assert img.format == "PNG" and img.width >= 480


def test_ray_local_matches_sequential(sequential, episodes, tmp_path):
    need_ray()
    out = tmp_path / "ray"
    result = eval_cli([episodes[0].parent / "ep_*.mcap"], out, "--every", EVERY, "--ray", "local", "--workers", 2,
                      "--json")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads(result.stdout)
    assert summary == json.loads((out / "summary.json").read_text()), "--json printed something else than summary.json"
    assert summary["runner"]["ray"] == "local" and summary["runner"]["workers"] == 2
    assert list(summary["episodes"]) == list(sequential["summary"]["episodes"])
    assert listing(out) == listing(sequential["out"])
    for p in episodes:
        same_outputs(sequential["out"] / f"{p.stem}.internvla.mcap", out / f"{p.stem}.internvla.mcap",
                     "--ray local vs sequential")
    pids = {e["pid"] for e in summary["episodes"].values()}
    assert len(pids) == 2, f"both Ray workers should have taken episodes: pids {pids}"
    assert os.getpid() not in pids
    assert summary["aggregate"] == sequential["summary"]["aggregate"]


def test_outputs_are_the_clis(internvla_bin, sequential, episodes, tmp_path):
    """An episode's outputs from the eval are those of `internvla infer EPISODE --out …` alone."""
    ep = episodes[1]
    out = tmp_path / "cli.internvla.mcap"
    result = subprocess.run([internvla_bin, "infer", str(ep), "--bundle", str(BUNDLE), "--embodiment", str(EMBODIMENT),
                             "--out", str(out), "--seed", str(SEED), "--every", str(EVERY)],
                            capture_output=True, text=True, timeout=TIMEOUT_S)
    assert result.returncode == 0, result.stderr[-3000:]
    same_outputs(sequential["out"] / f"{ep.stem}.internvla.mcap", out, "eval vs internvla infer")


# ------------------------------------------------------------------------------------- bad input

def check_failed_run(status: int, summary: dict, out: Path, good: Path, bad_key: str, kind: str, *words) -> dict:
    assert status == 1, "an eval with a failed episode must exit 1"
    assert list(summary["episodes"]) == [str(good)], "the good episode must still run"
    assert outputs_of(good.stem) <= listing(out)
    assert set(summary["errors"]) == {bad_key}, summary["errors"]
    error = summary["errors"][bad_key]
    assert error["type"] == kind, error
    for w in words:
        assert w in error["message"], f"the error does not name {w!r}: {error['message']}"
    assert summary["aggregate"]["failed"] == 1 and summary["aggregate"]["episodes"] == 1
    assert (out / "summary.png").is_file()
    return error


def test_missing_episode(tmp_path):
    missing = tmp_path / "nowhere" / "take_7.mcap"
    status, summary = eval_in_process([FIXTURE_EPISODE, missing], tmp_path / "out")
    check_failed_run(status, summary, tmp_path / "out", FIXTURE_EPISODE, str(missing), "AssetNotFoundError",
                     str(missing))
    assert not any(n.startswith("take_7") for n in listing(tmp_path / "out"))


def test_glob_matching_nothing(tmp_path):
    pattern = str(tmp_path / "takes" / "*.mcap")
    status, summary = eval_in_process([FIXTURE_EPISODE, pattern], tmp_path / "out")
    check_failed_run(status, summary, tmp_path / "out", FIXTURE_EPISODE, pattern, "InputError", pattern, "matches no")


def test_episode_lacking_the_mapped_camera(tmp_path):
    ep = fx.fixture_episode(frames=10)
    other = "/camera/other/compressed"
    ep = dataclasses.replace(
        ep, cameras=[dataclasses.replace(ep.cameras[0], topic=other)],
        frames=[dataclasses.replace(f, images={other: f.images[fx.CAMERA_TOPIC]}) for f in ep.frames])
    bad = write_ros2_episode(tmp_path / "no_camera.mcap", ep, layout=fx.LAYOUT)
    status, summary = eval_in_process([FIXTURE_EPISODE, bad], tmp_path / "out")
    check_failed_run(status, summary, tmp_path / "out", FIXTURE_EPISODE, str(bad), "InputError", fx.CAMERA_TOPIC)


def test_corrupt_episode(tmp_path):
    corrupt = tmp_path / "corrupt.mcap"
    data = FIXTURE_EPISODE.read_bytes()
    corrupt.write_bytes(data[: len(data) // 3])  # cut in the middle of a chunk: no summary, a torn record
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + os.urandom(4096))
    good = tmp_path / "good.mcap"
    shutil.copy(FIXTURE_EPISODE, good)
    status, summary = eval_in_process([good, corrupt, garbage], tmp_path / "out")
    assert status == 1
    assert list(summary["episodes"]) == [str(good)]
    assert set(summary["errors"]) == {str(corrupt), str(garbage)}, summary["errors"]
    for path, e in summary["errors"].items():
        assert e["type"] == "InputError" and path in e["message"], e
    assert "truncated" in summary["errors"][str(corrupt)]["message"]
    assert listing(tmp_path / "out") == outputs_of("good") | {"summary.json", "summary.png"}


def test_unreachable_ray_address(tmp_path):
    need_ray()
    out = tmp_path / "out"
    start = time.monotonic()
    result = eval_cli([FIXTURE_EPISODE], out, "--ray", "127.0.0.1:1", timeout=90)
    elapsed = time.monotonic() - start
    assert result.returncode == 2, (result.returncode, result.stderr[-3000:])
    assert "127.0.0.1:1" in result.stderr and "no Ray cluster" in result.stderr, result.stderr[-3000:]
    assert elapsed < 30, f"an unreachable address took {elapsed:.0f} s to report"
    assert not out.exists(), "nothing may be written when the eval cannot start"


# --------------------------------------------------------------------------------------- faults

def test_killed_worker_episode_runs_again(tmp_path):
    """Two Ray workers, four episodes at --every 1 (a chunk per observation: ep_1 40, the others 12);
    the worker running ep_1 is killed with SIGKILL 0.5 s into it (of ≥ 1.5 s). ep_1 runs again on a
    worker; each episode is in the summary once."""
    need_ray()
    folder = tmp_path / "episodes"
    folder.mkdir()
    frames = [12, 40, 12, 12]
    eps = [write_episode(folder / f"ep_{k}.mcap", n, seed=10 + k, hours=k) for k, n in enumerate(frames)]
    victim_ep = str(eps[1])
    killed: dict = {}

    def on_dispatch(job, worker, pid):
        if job.episode == victim_ep and job.attempt == 1:
            killed.update(pid=pid, worker=worker)
            threading.Timer(0.5, os.kill, (pid, signal.SIGKILL)).start()

    out = tmp_path / "out"
    config = EvalConfig(bundle=str(BUNDLE), embodiment=str(EMBODIMENT), episodes=[str(folder)], out=str(out),
                        seed=SEED, every=1, ray="local", workers=2, progress=False)
    summary, status = run_eval(config, on_dispatch=on_dispatch)
    assert killed, "ep_1 was never dispatched"
    assert status == 0, summary["errors"]
    assert list(summary["episodes"]) == [str(p) for p in eps], "every episode exactly once"
    assert summary["errors"] == {}
    attempts = {Path(k).name: e["attempts"] for k, e in summary["episodes"].items()}
    assert attempts == {"ep_0.mcap": 1, "ep_1.mcap": 2, "ep_2.mcap": 1, "ep_3.mcap": 1}, \
        f"the killed worker's episode should have run twice and the others once: {attempts}"
    assert summary["episodes"][victim_ep]["pid"] != killed["pid"]
    with pytest.raises(ProcessLookupError):
        os.kill(killed["pid"], 0)
    assert listing(out) == set().union(*(outputs_of(p.stem) for p in eps)) | {"summary.json", "summary.png"}, \
        "a killed worker's staged files must not stay behind"
    for p, n in zip(eps, frames, strict=True):
        assert summary["episodes"][str(p)]["metrics"]["chunks"] == n
    # The retried episode's outputs are those of a run in this process.
    alone = tmp_path / "alone"
    status, _ = eval_in_process([eps[1]], alone, "--every", 1)
    assert status == 0
    same_outputs(alone / "ep_1.internvla.mcap", out / "ep_1.internvla.mcap", "retried vs sequential")


# --------------------------------------------------------------------------------------- resume

def test_resume(episodes, tmp_path):
    out = tmp_path / "out"
    chosen = episodes[1:]
    status, first = eval_in_process(chosen, out)
    assert status == 0
    mtimes = {p: p.stat().st_mtime_ns for p in out.iterdir() if ".internvla." in p.name}
    (out / f"{chosen[0].stem}.internvla.png").unlink()  # an interrupted run: one output missing
    status, second = eval_in_process(chosen, out)
    assert status == 0
    resumed = {Path(k).name: e["resumed"] for k, e in second["episodes"].items()}
    assert resumed == {"ep_1.mcap": False, "ep_2.mcap": True, "ep_3.mcap": True}, resumed
    assert second["aggregate"]["resumed"] == 2 and second["timing"]["episodes_run"] == 1
    for p, t in mtimes.items():
        if not p.name.startswith("ep_1."):
            assert p.stat().st_mtime_ns == t, f"{p.name} was rewritten although its episode was done"
    for key in ("mse", "observations", "chunks"):
        assert second["aggregate"][key] == first["aggregate"][key]
    # Another seed: nothing is reused.
    status, third = eval_in_process(chosen, out, "--seed", SEED + 1)
    assert status == 0 and not any(e["resumed"] for e in third["episodes"].values())
    assert read_mcap(out / "ep_2.internvla.mcap").metadata["internvla"]["seed"] == str(SEED + 1)
    # Another bundle (a changed config.json: another bundle_hash): nothing is reused.
    bundle = tmp_path / "bundle"
    shutil.copytree(BUNDLE, bundle)
    (bundle / "config.json").write_text((bundle / "config.json").read_text() + "\n")
    status = main(["--bundle", str(bundle), "--embodiment", str(EMBODIMENT), "--out", str(out), "--seed",
                   str(SEED + 1), "--episodes", *map(str, chosen)])
    fourth = json.loads((out / "summary.json").read_text())
    assert status == 0 and fourth["bundle_hash"] != third["bundle_hash"]
    assert not any(e["resumed"] for e in fourth["episodes"].values())
    # The same again: everything is reused.
    status = main(["--bundle", str(bundle), "--embodiment", str(EMBODIMENT), "--out", str(out), "--seed",
                   str(SEED + 1), "--episodes", *map(str, chosen)])
    fifth = json.loads((out / "summary.json").read_text())
    assert status == 0 and all(e["resumed"] for e in fifth["episodes"].values())


def test_shared_stems_get_their_folder(tmp_path):
    """Two episodes both named episode.mcap (in a/ and b/) get a__episode… and b__episode… outputs."""
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        shutil.copy(FIXTURE_EPISODE, tmp_path / name / "episode.mcap")
    status, summary = eval_in_process([tmp_path / "*" / "episode.mcap"], tmp_path / "out")
    assert status == 0
    assert listing(tmp_path / "out") == outputs_of("a__episode") | outputs_of("b__episode") | {"summary.json",
                                                                                                "summary.png"}
    a, b = (comparable(tmp_path / "out" / f"{n}__episode.internvla.mcap") for n in ("a", "b"))
    assert a["chunks"] == b["chunks"] and a["channels"] == b["channels"]  # the metadata names each episode
    assert set(summary["episodes"]) == {str(tmp_path / n / "episode.mcap") for n in ("a", "b")}
