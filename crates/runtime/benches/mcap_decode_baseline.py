#!/usr/bin/env python3
"""Python baseline for MCAP episode decoding: the throughput of the `mcap` reader with the `mcap_ros2`
decoder, for the Rust episode reader's benchmark to compare with.

The episode is a zstd ROS 2 recording written by mcap_ros2's Writer (1 MiB chunks): a 640×480
rgb8 sensor_msgs/msg/Image camera at 30 Hz and a 7-joint sensor_msgs/msg/JointState at 100 Hz.
Its size is the uncompressed payload of all its messages (`--size-mb`, default 1024 MB =
1.024e9 bytes). The frames are a moving table-top scene with sensor noise, so zstd has real work to
do. The file is kept in a cache folder (default target/bench-data/ of the repository) and reused
when it is there.

The measurement: open the file, `make_reader(f, decoder_factories=[mcap_ros2 DecoderFactory()])`,
`iter_decoded_messages(log_time_order=False)` (file order, as a linear reader goes), touch every
decoded message. The best of `--repeats` passes (default 3) is reported. The first pass also warms
the page cache.

Prints one JSON line on stdout (progress goes to stderr):
    {"bytes": payload bytes decoded, "seconds": best pass, "mb_per_s": bytes / 1e6 / seconds,
     "messages": count, "file_bytes": size on disk, "repeats": N, "path": the episode, ...}

    .venv/bin/python crates/runtime/benches/mcap_decode_baseline.py [--size-mb 1024] [--repeats 3]
        [--cache-dir DIR] [--rewrite]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

REPO_ROOT = Path(__file__).resolve().parents[3]
FORMAT_VERSION = 1  # bump when the episode's content changes, so caches are rewritten
WIDTH, HEIGHT, CAMERA_HZ, JOINT_HZ = 640, 480, 30, 100
T0_NS = 1_700_000_000_000_000_000
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]

HEADER = """\
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
IMAGE_DEF = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
             "uint32 step\nuint8[] data\n" + HEADER)
JOINT_STATE_DEF = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n" + HEADER


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def scene(k: int, rng: np.random.Generator, base: np.ndarray) -> bytes:
    """Frame k: the base scene with a cube that moves and ±4 levels of sensor noise."""
    img = base.copy()
    x = 80 + (k * 3) % (WIDTH - 160)
    img[300:360, x:x + 60] = (200, 30, 25)
    img[:240, WIDTH - 120 - (k % 200):WIDTH - 110 - (k % 200)] = (90, 90, 95)
    noise = rng.integers(-4, 5, size=img.shape, dtype=np.int16)
    return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8).tobytes()


def base_scene() -> np.ndarray:
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    img = np.stack([140 + 50 * yy / HEIGHT, 150 + 25 * xx / WIDTH, 180 - 25 * yy / HEIGHT], axis=2)
    img[int(0.55 * HEIGHT):] = np.array([158, 115, 72]) + 8 * np.sin(xx[int(0.55 * HEIGHT):, :, None] / 5.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_episode(path: Path, size_bytes: int, seed: int = 0) -> None:
    frame_bytes = WIDTH * HEIGHT * 3
    frames = max(1, round(size_bytes / frame_bytes))
    duration_ns = frames * 1_000_000_000 // CAMERA_HZ
    rng = np.random.default_rng(seed)
    base = base_scene()
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    t_start = time.perf_counter()
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            image_schema = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF)
            joint_schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_DEF)
            cam_period, joint_period = 1_000_000_000 // CAMERA_HZ, 1_000_000_000 // JOINT_HZ
            k_cam = k_joint = 0
            while k_cam < frames or k_joint * joint_period < duration_ns:
                t_cam, t_joint = k_cam * cam_period, k_joint * joint_period
                if k_cam < frames and (t_cam <= t_joint or k_joint * joint_period >= duration_ns):
                    t = T0_NS + t_cam
                    msg = {"header": {"stamp": stamp(t), "frame_id": "camera_color_optical_frame"}, "height": HEIGHT,
                           "width": WIDTH, "encoding": "rgb8", "is_bigendian": 0, "step": WIDTH * 3,
                           "data": scene(k_cam, rng, base)}
                    w.write_message("/camera/color/image_raw", image_schema, msg, log_time=t + 9_000_000,
                                    publish_time=t + 9_000_000, sequence=k_cam)
                    k_cam += 1
                    if k_cam % 100 == 0:
                        log(f"  {k_cam}/{frames} frames ({time.perf_counter() - t_start:.0f} s)")
                else:
                    t = T0_NS + t_joint
                    q = np.sin(0.3 * (t_joint / 1e9) + np.arange(7)).tolist()
                    msg = {"header": {"stamp": stamp(t), "frame_id": "base_link"}, "name": JOINTS, "position": q,
                           "velocity": [0.0] * 7, "effort": [0.0] * 7}
                    w.write_message("/joint_states", joint_schema, msg, log_time=t + 1_000_000,
                                    publish_time=t + 1_000_000, sequence=k_joint)
                    k_joint += 1
            w.finish()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    log(f"wrote {path} ({path.stat().st_size / 1e6:.0f} MB on disk) in {time.perf_counter() - t_start:.0f} s")


def decode_pass(path: Path) -> tuple[float, int, int]:
    """(seconds, messages, payload bytes) of one decoding pass over the file."""
    t0 = time.perf_counter()
    messages = payload = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            messages += 1
            payload += len(message.data)
            _ = decoded.header.stamp.nanosec  # the decoded object is really there
    return time.perf_counter() - t0, messages, payload


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size-mb", type=float, default=1024.0,
                    help="uncompressed payload of the episode in MB (1e6 bytes); default 1024")
    ap.add_argument("--repeats", type=int, default=3, help="decoding passes; the best is reported (default 3)")
    ap.add_argument("--cache-dir", type=Path, default=REPO_ROOT / "target" / "bench-data")
    ap.add_argument("--rewrite", action="store_true", help="write the episode again even if it is cached")
    args = ap.parse_args(argv)
    if args.size_mb <= 0 or args.repeats < 1:
        ap.error("--size-mb must be > 0 and --repeats ≥ 1")
    args.cache_dir.mkdir(parents=True, exist_ok=True)
    size_bytes = int(args.size_mb * 1e6)
    path = args.cache_dir / f"mcap_decode_{args.size_mb:g}mb_v{FORMAT_VERSION}.mcap"
    if args.rewrite or not path.exists():
        log(f"writing {path} ({args.size_mb:g} MB of payload, zstd)")
        write_episode(path, size_bytes)
    else:
        log(f"reusing {path}")
    passes = []
    for r in range(args.repeats):
        seconds, messages, payload = decode_pass(path)
        passes.append(seconds)
        log(f"  pass {r + 1}/{args.repeats}: {seconds:.3f} s, {payload / 1e6 / seconds:.0f} MB/s")
    best = min(passes)
    versions = {p: importlib.metadata.version(p) for p in ("mcap", "mcap-ros2-support", "zstandard")}
    print(json.dumps({"bytes": payload, "seconds": round(best, 6), "mb_per_s": round(payload / 1e6 / best, 3),
                      "messages": messages, "file_bytes": path.stat().st_size, "repeats": args.repeats,
                      "passes_s": [round(s, 6) for s in passes], "path": str(path), "order": "file",
                      "reader": "mcap.reader.make_reader + mcap_ros2.decoder.DecoderFactory", "versions": versions}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
