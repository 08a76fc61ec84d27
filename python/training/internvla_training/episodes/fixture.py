"""The committed fixture episode tests/fixtures/episodes/panda_tiny/ (episode.mcap + embodiment.toml)
for the fixture bundle tests/fixtures/policy/tiny_a15_f32, and the episodes built like it.

    python -m internvla_training.episodes.fixture            # rewrite the fixture
    python -m internvla_training.episodes.fixture --check    # regenerate in a temp dir, compare bytes

Reproducible: fixed seeds, fixed stamps, Pillow's JPEG encoder and zstd at their pinned versions."""

from __future__ import annotations

import argparse
import filecmp
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from .episode import CameraStream, Episode, Frame, JointStream, ee_trajectory, grid, moving_scene
from .mapfile import embodiment_with_map
from .ros2 import Layout, write_ros2_episode

REPO_ROOT = Path(__file__).resolve().parents[4]
BUNDLE = REPO_ROOT / "tests" / "fixtures" / "policy" / "tiny_a15_f32"
FIXTURE_DIR = REPO_ROOT / "tests" / "fixtures" / "episodes" / "panda_tiny"

TASK = "pick up the cube"
CAMERA_TOPIC = "/camera/image/compressed"
STATE_TOPIC = "/robot/state"
ACTION_TOPIC = "/robot/command"
INSTRUCTION_TOPIC = "/robot/instruction"
CAMERA_INFO_TOPIC = "/camera/camera_info"
JOINTS = ["ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw", "gripper"]  # the map's (model's) order
STATE_PUBLISH_ORDER = ["gripper", "ee_yaw", "ee_x", "ee_pitch", "ee_y", "ee_roll", "ee_z"]
ACTION_PUBLISH_ORDER = ["ee_z", "ee_y", "ee_x", "gripper", "ee_yaw", "ee_pitch", "ee_roll"]
FRAMES, RATE_HZ, HEIGHT, WIDTH, JPEG_QUALITY = 40, 10.0, 96, 128, 85
LAYOUT = Layout(compression="zstd", chunk_size=32 * 1024)


def pose_stats() -> tuple[np.ndarray, np.ndarray]:
    stats = json.loads((BUNDLE / "stats.json").read_text())["panda"]["state.ee_pose"]
    return np.asarray(stats["mean"], np.float64), np.asarray(stats["std"], np.float64)


def fixture_episode(frames: int = FRAMES, seed: int = 0, t0_ns: int | None = None) -> Episode:
    """The fixture's episode (or one like it: another length, seed or start)."""
    mean, std = pose_stats()
    state, action = ee_trajectory(frames, mean, std, seed=seed)
    scene = moving_scene(frames, HEIGHT, WIDTH, seed=seed)
    stamps = grid(frames, RATE_HZ) if t0_ns is None else grid(frames, RATE_HZ, t0_ns)
    return Episode(
        frames=[Frame(stamp_ns=t, images={CAMERA_TOPIC: img}, state=s, action=a)
                for t, img, s, a in zip(stamps, scene, state, action, strict=True)],
        cameras=[CameraStream(CAMERA_TOPIC, encoding="jpeg", compressed=True, jpeg_quality=JPEG_QUALITY,
                              log_delay_ns=12_000_000)],
        state=JointStream(STATE_TOPIC, JOINTS, publish_order=STATE_PUBLISH_ORDER, log_delay_ns=2_000_000),
        action=JointStream(ACTION_TOPIC, JOINTS, publish_order=ACTION_PUBLISH_ORDER, log_delay_ns=3_000_000),
        instruction=TASK, instruction_topic=INSTRUCTION_TOPIC,
        metadata={"episode": {"task": TASK, "robot": "panda", "source": "internvla_training.episodes.fixture"}},
        camera_info_topic=CAMERA_INFO_TOPIC)


def fixture_map(**overrides) -> dict:
    """The fixture's [mcap] map arguments (see mapfile.mcap_map)."""
    args = dict(rate_hz=10, time="header", max_skew_ms=50, instruction={"topic": INSTRUCTION_TOPIC},
                cameras={"image": CAMERA_TOPIC},
                state={"topic": STATE_TOPIC, "field": "position", "names": JOINTS},
                action={"topic": ACTION_TOPIC, "field": "position", "names": JOINTS})
    args.update(overrides)
    return args


def write_fixture(out_dir: Path) -> dict[str, int]:
    out_dir.mkdir(parents=True, exist_ok=True)
    write_ros2_episode(out_dir / "episode.mcap", fixture_episode(), layout=LAYOUT)
    (out_dir / "embodiment.toml").write_text(embodiment_with_map(BUNDLE / "embodiment.toml", **fixture_map()))
    return {p.name: p.stat().st_size for p in sorted(out_dir.iterdir())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=FIXTURE_DIR)
    ap.add_argument("--check", action="store_true", help="regenerate in a temp dir and compare with --out")
    args = ap.parse_args(argv)
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            write_fixture(Path(tmp))
            bad = [n for n in ("episode.mcap", "embodiment.toml")
                   if not filecmp.cmp(Path(tmp) / n, args.out / n, shallow=False)]
        print("fixture up to date" if not bad else f"fixture differs: {bad}")
        return 1 if bad else 0
    sizes = write_fixture(args.out)
    for name, size in sizes.items():
        print(f"{args.out / name}: {size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
