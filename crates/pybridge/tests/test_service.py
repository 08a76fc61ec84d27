"""The action service end to end: `internvla serve` (the Rust CLI) and Python clients in other
processes over iceoryx2 shared memory. Each test serves under its own unique name.

- the module's ServiceClient and a plain `iceoryx2` + ctypes client (examples/service) give the
  actions `Policy.infer` gives for the same input and noise
- load: 4 client processes × 1000 transport-only requests, no reply lost or misrouted; 4 × 50
  through the real tiny policy; p50/p99 printed
- a client SIGKILLed mid-request: the others are served; a SIGKILLed service's leftovers are
  detected and cleaned by the next one; SIGTERM stops it cleanly
- each bad input of the issue: an error reply or a clear exception, and the service stays up
- shared memory is not writable by other users
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _service import Serve, cli, clean_dead_iceoryx2_nodes, dead_nodes, run_python, unique_name
from _support import REPO, Golden, max_abs

BUNDLE = REPO / "tests" / "fixtures" / "policy" / "tiny_a15_f32"
URDF = REPO / "tests" / "fixtures" / "urdf"
EXAMPLE = REPO / "examples" / "service" / "plain_python_client.py"


@pytest.fixture(scope="module")
def golden() -> Golden:
    return Golden.open("tiny_a15_f32")


@pytest.fixture(scope="module")
def policy(internvla):
    return internvla.Policy.load(BUNDLE)


@pytest.fixture(scope="module")
def served():
    """One policy service for the module: 10 Hz, requests up to 400 kB."""
    with Serve(unique_name("policy"), "--bundle", str(BUNDLE), "--hz", "10",
               "--max-request-bytes", "400000") as s:
        yield s
    clean_dead_iceoryx2_nodes()


def test_service_client_equals_policy_infer(internvla, served, policy, golden):
    client = internvla.ServiceClient(served.name, timeout_ms=30000)
    images, state, task = golden.observation()
    via_service = client.infer(images, state, task, noise=golden.noise)
    in_process = policy.infer(images, state, task, noise=golden.noise)
    assert type(via_service) is type(in_process)
    assert via_service.actions.shape == in_process.actions.shape == (50, 7)
    assert max_abs(via_service.actions, in_process.actions) <= 1e-6
    assert max_abs(via_service.actions_model, in_process.actions_model) <= 1e-6
    h = via_service.header
    assert h["status"] == "ok" and h["transport_only"] is False
    assert h["bundle_hash"] == policy.bundle_hash
    assert h["dt"] == pytest.approx(0.1) and h["t0_ns"] == h["observation_stamp_ns"] > 0
    assert h["timings_ms"]["total"] > 0 and "step_9" in h["timings_ms"]
    # A seed gives the seeded chunk, as in-process.
    a = client.infer(images, state, task, seed=3).actions
    assert max_abs(a, policy.infer(images, state, task, seed=3).actions) <= 1e-6


def test_plain_iceoryx2_client_equals_policy_infer(served, policy, golden, tmp_path):
    """examples/service/plain_python_client.py: only iceoryx2 + ctypes + numpy."""
    images, state, task = golden.observation()
    frame = tmp_path / "image.npy"
    np.save(frame, images["image"])
    out = tmp_path / "chunk.npz"
    r = subprocess.run(
        [sys.executable, str(EXAMPLE), "--name", served.name, "--image", f"image={frame}",
         "--state=" + ",".join(repr(float(v)) for v in state), "--task", task, "--seed", "5",
         "--out", str(out)],
        capture_output=True, text=True, timeout=120, cwd=REPO,
    )
    assert r.returncode == 0, r.stderr
    assert "import internvla" not in EXAMPLE.read_text()
    header = json.loads(r.stdout)["header"]
    assert header["status"] == "ok" and header["dim"] == 7
    want = policy.infer(images, state, task, seed=5).actions
    assert max_abs(np.load(out)["actions"], want) <= 1e-6


def test_publish_latest_and_follower(internvla, served, policy, golden):
    client = internvla.ServiceClient(served.name, timeout_ms=30000)
    images, state, task = golden.observation()
    assert client.latest() is None
    rid = client.publish(images, state, task, seed=11)
    chunk = client.latest(wait_ms=30000)
    assert chunk is not None and chunk.header["request_id"] == rid
    assert max_abs(chunk.actions, policy.infer(images, state, task, seed=11).actions) <= 1e-6
    assert client.latest() is None, "the same chunk is never returned twice"
    follower = internvla.Follower(overlap=3, max_age_ms=10_000)
    follower.push(chunk)
    t0, dt = chunk.header["t0_ns"], chunk.header["dt_ns"]
    np.testing.assert_array_equal(follower.action(t0 + 4 * dt + dt // 2), chunk.actions[4])
    with pytest.raises(internvla.FollowerError, match="exhausted"):
        follower.action(t0 + 50 * dt)


def _percentiles(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"p50 {np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms (N={a.size})"


LOAD_CLIENT = r"""
import sys, time, json, numpy as np, internvla
name, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
client = internvla.ServiceClient(name, timeout_ms=60000)
rng = np.random.default_rng(seed)
img = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
state = [0.316, -0.438, 0.353, -1.026, 0.718, -0.395, 0.056]
ms, bad = [], 0
for i in range(n):
    t = time.perf_counter()
    c = client.infer({"image": img}, state, "pick up the cube", seed=i)
    ms.append((time.perf_counter() - t) * 1e3)
    h = c.header
    rid = h["request_id"]
    # A misrouted reply would carry another request's id (in the header and, transport-only,
    # in every action value).
    if h["transport_only"] and not np.all(c.actions == np.float32(rid)):
        bad += 1
print(json.dumps({"ms": ms, "bad": bad, "transport_only": h["transport_only"]}))
"""


def _load(name: str, clients: int, per_client: int) -> list[float]:
    procs = [subprocess.Popen([sys.executable, "-c", LOAD_CLIENT, name, str(per_client), str(k)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k in range(clients)]
    all_ms = []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        r = json.loads(out)
        assert len(r["ms"]) == per_client, "lost replies"
        assert r["bad"] == 0, "misrouted replies"
        all_ms += r["ms"]
    return all_ms


def test_load_transport_only_4x1000():
    name = unique_name("load")
    with Serve(name, "--bundle", str(BUNDLE), "--transport-only") as s:
        assert "transport-only" in s.ready_line
        ms = _load(name, 4, 1000)
    print(f"\nservice load, transport-only, 4 clients × 1000, 224² view, 50×7 chunk: {_percentiles(ms)}")


def test_load_policy_4x50(served):
    ms = _load(served.name, 4, 50)
    print(f"\nservice load, tiny policy, 4 clients × 50: {_percentiles(ms)}")


KILLED_CLIENT = r"""
import sys, numpy as np, internvla
client = internvla.ServiceClient(sys.argv[1], timeout_ms=60000)
img = np.zeros((224, 224, 3), np.uint8)
print("sending", flush=True)
client.infer({"image": img}, [0.1] * 7, "pick up the cube", seed=0)
"""


def test_a_client_killed_mid_request_does_not_stop_the_service(internvla, served, golden):
    p = subprocess.Popen([sys.executable, "-c", KILLED_CLIENT, served.name],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("sending")
    time.sleep(0.05)  # the request is in the server's hands
    p.kill()
    p.wait(10)
    client = internvla.ServiceClient(served.name, timeout_ms=30000)
    images, state, task = golden.observation()
    for _ in range(3):
        assert client.infer(images, state, task, seed=1).header["status"] == "ok"
    assert served.alive()


def test_shared_memory_is_not_writable_by_others(served):
    """iceoryx2 0.10 without its dev_permissions feature: data segments 0600. Its node registry
    (*.global_mgmt, no payloads) is 0666 by iceoryx2's design."""
    shm = [p for p in Path("/dev/shm").glob("iox2_*") if not p.name.endswith("global_mgmt")]
    assert shm, "no iceoryx2 shared memory found"
    for p in shm:
        try:
            mode = p.stat().st_mode
        except FileNotFoundError:
            continue  # another test's segment went away meanwhile
        assert not mode & (stat.S_IWGRP | stat.S_IWOTH), f"{p} is {oct(mode & 0o777)}"


# --- Bad input: an error reply or a clear exception, and the service stays up -----------------


def _still_serving(internvla, name, golden):
    c = internvla.ServiceClient(name, timeout_ms=30000)
    images, state, task = golden.observation()
    assert c.infer(images, state, task, seed=0).header["status"] == "ok"


@pytest.mark.parametrize("case", ["four_views", "no_view", "rgba_view", "unknown_camera",
                                  "huge_view", "state_length", "nan_state", "noise_shape",
                                  "over_max_request"])
def test_bad_requests(internvla, served, golden, case):
    client = internvla.ServiceClient(served.name, timeout_ms=30000)
    images, state, task = golden.observation()
    img = images["image"]
    bad = {
        "four_views": ({f"c{i}": img for i in range(4)}, state, "views"),
        "no_view": ({}, state, "views"),
        "rgba_view": ({"image": np.zeros((8, 8, 4), np.uint8)}, state, "images"),
        "unknown_camera": ({"wrist": img}, state, "unknown camera"),
        "huge_view": ({"image": np.zeros((5000, 2, 3), np.uint8)}, state, "5000"),
        "state_length": (images, state[:5], "state has 5 values"),
        "nan_state": (images, np.where(np.arange(7) == 2, np.nan, state), "NaN"),
        "noise_shape": (images, state, "noise has"),
        # 400×400×3 bytes exceed --max-request-bytes 400000.
        "over_max_request": ({"image": np.zeros((400, 400, 3), np.uint8)}, state, "maximum of 400000"),
    }[case]
    kwargs = {"noise": np.zeros((10, 32), np.float32)} if case == "noise_shape" else {"seed": 0}
    with pytest.raises(internvla.Error, match=re.escape(bad[2])) as e:
        client.infer(bad[0], bad[1], task, **kwargs)
    assert isinstance(e.value, (ValueError, TypeError)), type(e.value)
    _still_serving(internvla, served.name, golden)


def test_garbage_from_a_plain_client_gets_an_error_reply(internvla, served, golden):
    """A plain iceoryx2 client sending bytes with a wrong magic: status 4, service up."""
    code = r"""
import ctypes, sys, time, iceoryx2 as iox2
sys.path.insert(0, sys.argv[2])
from plain_python_client import ObservationHeader, ChunkHeader, text
iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
svc = (node.service_builder(iox2.ServiceName.new(sys.argv[1] + "/infer"))
       .request_response(iox2.Slice[ctypes.c_uint8], iox2.Slice[ctypes.c_float])
       .request_header(ObservationHeader).response_header(ChunkHeader).open())
client = svc.client_builder().initial_max_slice_len(64).create()
req = client.loan_slice_uninit(64)
ctypes.memmove(req.user_header(), b"\xff" * ctypes.sizeof(ObservationHeader), ctypes.sizeof(ObservationHeader))
pending = req.assume_init().send()
while (r := pending.receive()) is None:
    time.sleep(0.001)
h = r.user_header().contents
print(h.status, text(h.message))
"""
    r = run_python(code, served.name, str(EXAMPLE.parent))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("4 not an internvla observation"), r.stdout
    _still_serving(internvla, served.name, golden)


def test_unknown_service_name(internvla):
    with pytest.raises(internvla.ServiceError, match="is `internvla serve --name"):
        internvla.ServiceClient(unique_name("nobody"), timeout_ms=100)


FOREIGN_SERVICE = r"""
import ctypes, sys, iceoryx2 as iox2
node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
other = (node.service_builder(iox2.ServiceName.new(sys.argv[1] + "/infer"))
         .request_response(ctypes.c_uint64, ctypes.c_uint64).create())
print("ready", flush=True)
sys.stdin.readline()
"""


def test_a_client_of_an_incompatible_payload_type(internvla):
    """Another program owns a service NAME/infer of other types (u64 → u64): the module's client
    refuses it by name. (The foreign service lives in its own process, as it would; in this one,
    iceoryx2's lock-based liveness checks cannot see locks this process holds.)"""
    name = unique_name("incompatible")
    owner = subprocess.Popen([sys.executable, "-c", FOREIGN_SERVICE, name], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert owner.stdout.readline().startswith("ready"), owner.stderr.read()
        with pytest.raises(internvla.ServiceError, match="another payload type"):
            internvla.ServiceClient(name, timeout_ms=100)
    finally:
        owner.communicate("\n", timeout=30)


def _serve_fails(*args: str) -> str:
    r = subprocess.run([str(cli()), "serve", "--name", unique_name("bad"), "--bundle", str(BUNDLE), *args],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode != 0
    return r.stderr


def test_serve_refuses_a_urdf_that_does_not_parse():
    assert "URDF does not parse" in _serve_fails("--urdf", str(URDF / "not_urdf.urdf"))


def test_serve_refuses_a_urdf_that_lacks_a_mapped_joint(tmp_path):
    emb = (BUNDLE / "embodiment.toml").read_text() + (
        '\n[safety]\njoints = ["panda_joint1", "no_such_joint"]\n')
    (tmp_path / "embodiment.toml").write_text(emb)
    err = _serve_fails("--embodiment", str(tmp_path / "embodiment.toml"), "--urdf", str(URDF / "panda.urdf"))
    assert 'no joint "no_such_joint"' in err and "panda_joint7" in err, err
