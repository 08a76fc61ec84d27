#!/usr/bin/env python3
"""A client of `internvla serve` that uses only the `iceoryx2` PyPI package (0.10.0), ctypes and
numpy: no `internvla` import. It mirrors the wire types of docs/service.md, sends one
observation to NAME/infer and prints the chunk's header and actions as JSON.

    internvla serve --bundle tests/fixtures/policy/tiny_a15_f32 --name demo &
    python examples/service/plain_python_client.py --name demo --image image=frame.npy \\
        --state=0.316,-0.438,0.353,-1.026,0.718,-0.395,0.056 --task "pick up the cube" --seed 0

`--image NAME=FILE.npy` takes a uint8 [H, W, 3] RGB array (a random 224×224 frame when none is
given, for the camera `image`). `--out FILE.npz` also saves `actions` and `actions_model`.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import sys
import time

import iceoryx2 as iox2
import numpy as np

MAGIC = int.from_bytes(b"IVLA", "little")
WIRE_VERSION = 1
OBS_FLAG_SEED = 1
OBS_FLAG_NOISE = 2
CHUNK_FLAG_TRANSPORT_ONLY = 1
CHUNK_FLAG_END_EFFECTOR = 2
STATUS = {0: "ok", 1: "clipped", 2: "stale", 3: "rejected", 4: "bad request", 5: "error"}
TIMING_NAMES = ["preprocess", "vision", "prefix", "foresight", "post", "safety", "total", "service"]
GATES = ["nonfinite", "joint_position", "joint_velocity", "max_step", "workspace", "staleness"]


class ViewHeader(ctypes.Structure):
    _fields_ = [("name", ctypes.c_uint8 * 32), ("height", ctypes.c_uint32), ("width", ctypes.c_uint32)]

    @staticmethod
    def type_name() -> str:
        return "internvla::ViewHeader.v1"


class ObservationHeader(ctypes.Structure):
    """304 bytes, alignment 8: the user header of NAME/infer requests and NAME/observation."""
    _fields_ = [
        ("magic", ctypes.c_uint32), ("version", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64), ("seed", ctypes.c_uint64),
        ("flags", ctypes.c_uint32), ("view_count", ctypes.c_uint32), ("state_len", ctypes.c_uint32),
        ("task_len", ctypes.c_uint32), ("noise_len", ctypes.c_uint32), ("reserved", ctypes.c_uint32),
        ("views", ViewHeader * 3), ("state", ctypes.c_float * 32),
    ]

    @staticmethod
    def type_name() -> str:  # must equal the Rust #[type_name]
        return "internvla::ObservationHeader.v1"


class ChunkHeader(ctypes.Structure):
    """592 bytes, alignment 8: the user header of NAME/infer responses and NAME/chunk."""
    _fields_ = [
        ("magic", ctypes.c_uint32), ("version", ctypes.c_uint32),
        ("request_id", ctypes.c_uint64), ("sequence", ctypes.c_uint64),
        ("observation_stamp_ns", ctypes.c_uint64), ("t0_ns", ctypes.c_uint64),
        ("t_ready_ns", ctypes.c_uint64), ("dt_ns", ctypes.c_uint64),
        ("horizon", ctypes.c_uint32), ("dim", ctypes.c_uint32),
        ("model_horizon", ctypes.c_uint32), ("model_dim", ctypes.c_uint32),
        ("status", ctypes.c_uint32), ("flags", ctypes.c_uint32),
        ("clipped", ctypes.c_uint32), ("steps", ctypes.c_uint32),
        ("violations", ctypes.c_uint32 * 6), ("reserved", ctypes.c_uint32 * 2),
        ("end_effector", ctypes.c_double * 3), ("bundle_hash", ctypes.c_uint8 * 64),
        ("timings_ms", ctypes.c_float * 32), ("message", ctypes.c_uint8 * 256),
    ]

    @staticmethod
    def type_name() -> str:
        return "internvla::ChunkHeader.v1"


def text(field) -> str:
    return bytes(field).split(b"\0", 1)[0].decode("utf-8", "replace")


def infer(name: str, images: dict[str, np.ndarray], state: np.ndarray, task: str,
          seed: int | None, timeout_s: float) -> dict:
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    service = (node.service_builder(iox2.ServiceName.new(f"{name}/infer"))
               .request_response(iox2.Slice[ctypes.c_uint8], iox2.Slice[ctypes.c_float])
               .request_header(ObservationHeader)
               .response_header(ChunkHeader)
               .open())
    task_bytes = task.encode("utf-8")
    payload = b"".join(np.ascontiguousarray(img, dtype=np.uint8).tobytes() for img in images.values()) + task_bytes
    client = (service.client_builder().initial_max_slice_len(len(payload))
              .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo).create())
    request = client.loan_slice_uninit(len(payload))
    h = request.user_header().contents
    h.magic, h.version, h.request_id = MAGIC, WIRE_VERSION, 1
    h.stamp_ns = time.time_ns()
    h.flags, h.seed = (OBS_FLAG_SEED, seed) if seed is not None else (0, 0)
    h.view_count, h.state_len, h.task_len, h.noise_len = len(images), len(state), len(task_bytes), 0
    for slot, (camera, img) in enumerate(images.items()):
        raw = camera.encode("utf-8")
        ctypes.memmove(h.views[slot].name, raw, len(raw))
        h.views[slot].height, h.views[slot].width = img.shape[0], img.shape[1]
    for i, v in enumerate(state):
        h.state[i] = float(v)
    # A [u8] slice: its length is in bytes, which here are also its elements.
    ctypes.memmove(request.payload().as_ptr(), payload, len(payload))
    pending = request.assume_init().send()
    deadline = time.monotonic() + timeout_s
    while True:
        response = pending.receive()
        if response is not None:
            break
        if time.monotonic() > deadline:
            raise TimeoutError(f"{name}/infer did not reply within {timeout_s} s")
        time.sleep(0.0002)
    r = response.user_header().contents
    if r.magic != MAGIC or r.request_id != 1:
        raise RuntimeError("not the reply to this request")
    if r.status >= 4:
        raise RuntimeError(f"{STATUS[r.status]}: {text(r.message)}")
    # Pitfall of iceoryx2 0.10 in Python: the [f32] slice's length reads in bytes; take the
    # element counts from the header instead.
    n_actions, n_model = r.horizon * r.dim, r.model_horizon * r.model_dim
    values = np.frombuffer(response.payload().as_memory_view(), dtype=np.float32, count=n_actions + n_model).copy()
    timings = {n: float(r.timings_ms[i]) for i, n in enumerate(TIMING_NAMES) if np.isfinite(r.timings_ms[i])}
    return {
        "header": {
            "request_id": r.request_id, "sequence": r.sequence, "status": STATUS.get(r.status, r.status),
            "observation_stamp_ns": r.observation_stamp_ns, "t0_ns": r.t0_ns, "t_ready_ns": r.t_ready_ns,
            "dt_ns": r.dt_ns, "horizon": r.horizon, "dim": r.dim,
            "transport_only": bool(r.flags & CHUNK_FLAG_TRANSPORT_ONLY),
            "end_effector": list(r.end_effector) if r.flags & CHUNK_FLAG_END_EFFECTOR else None,
            "violations": dict(zip(GATES, r.violations)), "clipped": r.clipped,
            "bundle_hash": text(r.bundle_hash), "timings_ms": timings,
            "warnings": [w for w in text(r.message).split("\n") if w],
        },
        "actions": values[:n_actions].reshape(r.horizon, r.dim),
        "actions_model": values[n_actions:].reshape(r.model_horizon, r.model_dim),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", required=True)
    ap.add_argument("--image", action="append", default=[], metavar="NAME=FILE.npy")
    ap.add_argument("--state", required=True)
    ap.add_argument("--task", required=True)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds")
    ap.add_argument("--out", help="also save actions and actions_model (.npz)")
    args = ap.parse_args()
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    images = {}
    for spec in args.image:
        camera, _, path = spec.partition("=")
        images[camera] = np.load(path)
    if not images:
        images["image"] = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
    state = np.array([float(v) for v in args.state.split(",")], dtype=np.float32)
    result = infer(args.name, images, state, args.task, args.seed, args.timeout)
    if args.out:
        np.savez(args.out, actions=result["actions"], actions_model=result["actions_model"])
    print(json.dumps({"header": result["header"], "actions": result["actions"].tolist()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
