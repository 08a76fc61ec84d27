"""Expert episodes of the reaching task as ROS 2 MCAP files (mcap_ros2's Writer, through
`internvla_training.episodes`), with the embodiment.toml whose `[mcap]` map reads them.

One file per episode, `EPISODE_STEPS` frames on the 10 Hz grid; frame k holds
- both cameras (sensor_msgs/msg/CompressedImage, PNG: lossless, and small for flat scenes),
- the joint state q_k (sensor_msgs/msg/JointState `position`, URDF joint names),
- the expert's command at k (JointState `position` on the command topic: the absolute joint
  target sent at t_k, reached at t_{k+1}),
and the instruction (std_msgs/msg/String) is published once before the first frame. An MCAP
metadata record "episode" names the task, the target's colour/column/row, the split and the seed.

    python -m internvla_training sim-episodes --out DIR --episodes N --seed S [--split train|heldout]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..episodes import CameraStream, Episode, Frame, JointStream, Layout, T0_NS, grid, write_ros2_episode
from ..episodes.mapfile import mcap_map
from .arm import load_arm
from .scene import BLOCKS, SPLITS
from .sim import CAMERAS, RATE_HZ, PlanarArmSim

EPISODE_STEPS = 40
ROBOT = "planar_arm"
STATE_FEATURE = "observation.state"
ACTION_FEATURE = "action"
TOPICS = {"top": "/top_camera/image/compressed", "wrist": "/wrist_camera/image/compressed",
          "state": "/arm/joint_states", "action": "/arm/joint_command", "instruction": "/task/instruction"}
LAYOUT = Layout(compression="zstd", chunk_size=256 * 1024)
EPISODE_SPACING_NS = 100 * 1_000_000_000  # episodes start 100 s apart (distinct, realistic stamps)


def embodiment_toml(joint_names: list[str] | None = None) -> str:
    """The task's embodiment.toml: two cameras (top = slot 0, wrist = slot 1), the joint state and
    absolute joint actions in URDF order, mean_std statistics under robot "planar_arm", and the
    `[mcap]` map of the episodes written here."""
    names = joint_names or load_arm().joint_names
    dim = len(names)
    falses = ", ".join(["false"] * dim)
    head = f"""\
# The planar-arm reaching task (internvla_training.sim): joint-position control at {RATE_HZ:g} Hz.
name = "planar_arm_reach"
robot = "{ROBOT}"
control_mode = "joint"
normalization = "mean_std"
cameras = ["top", "wrist"]

[state]
features = ["{STATE_FEATURE}"]
dim = {dim}

[action]
features = ["{ACTION_FEATURE}"]
dim = {dim}
# Absolute commanded joint positions (see internvla_training/sim/sim.py for why).
delta = [{falses}]
clip_to_stats = true
"""
    mapping = mcap_map(rate_hz=RATE_HZ, time="header", max_skew_ms=50,
                       instruction={"topic": TOPICS["instruction"]},
                       cameras={cam: TOPICS[cam] for cam in CAMERAS},
                       state={"topic": TOPICS["state"], "field": "position", "names": names},
                       action={"topic": TOPICS["action"], "field": "position", "names": names})
    return head + "\n" + mapping


def episode_seed(seed: int, index: int, split: str) -> int:
    """A reproducible per-episode seed; train and heldout draw from separate streams."""
    return int(np.random.SeedSequence([seed, SPLITS.index(split), index]).generate_state(1)[0])


def expert_episode(seed: int, split: str = "train", steps: int = EPISODE_STEPS, t0_ns: int = T0_NS,
                   sim: PlanarArmSim | None = None, blocks: tuple[int, int] = BLOCKS) -> Episode:
    """One expert demonstration: reset with `seed`, then `steps` frames of (observe, command, step)."""
    sim = sim or PlanarArmSim()
    obs = sim.reset(seed, split=split, blocks=blocks)
    names = sim.arm.joint_names
    frames = []
    for stamp in grid(steps, sim.rate_hz, t0_ns):
        command = sim.expert_command()
        frames.append(Frame(stamp_ns=stamp, images={TOPICS[c]: obs.images[c] for c in CAMERAS},
                            state=obs.state.copy(), action=command.copy()))
        obs = sim.step(command)
    target = sim.scene.target_block
    return Episode(
        frames=frames,
        cameras=[CameraStream(TOPICS[c], encoding="png", compressed=True, frame_id=f"{c}_camera_optical_frame",
                              log_delay_ns=5_000_000) for c in CAMERAS],
        state=JointStream(TOPICS["state"], names, log_delay_ns=1_000_000),
        action=JointStream(TOPICS["action"], names, log_delay_ns=1_000_000),
        instruction=sim.scene.instruction, instruction_topic=TOPICS["instruction"],
        metadata={"episode": {"task": sim.scene.instruction, "robot": ROBOT, "split": split, "seed": str(seed),
                              "target_colour": target.colour, "target_column": target.column,
                              "target_row": target.row, "heldout_binding": str(sim.scene.heldout).lower(),
                              "source": "internvla_training.sim"}})


def _write_atomic(path: Path, write) -> Path:
    """Writes through a temp file in the same folder, renamed into place (no half files)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def generate_episodes(out_dir: str | Path, n: int, seed: int, split: str = "train",
                      steps: int = EPISODE_STEPS, progress=None, blocks: tuple[int, int] = BLOCKS) -> list[Path]:
    """Writes `n` expert episodes `{split}_{k:05d}.mcap` and `embodiment.toml` into `out_dir`;
    returns the episode paths. Reproducible: the same (n, seed, split, blocks) gives the same files."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not one of {SPLITS}")
    if n < 0:
        raise ValueError(f"n = {n}: the number of episodes cannot be negative")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = PlanarArmSim()
    _write_atomic(out / "embodiment.toml", lambda p: p.write_text(embodiment_toml(sim.arm.joint_names)))
    paths = []
    for k in range(n):
        ep = expert_episode(episode_seed(seed, k, split), split, steps, T0_NS + k * EPISODE_SPACING_NS, sim, blocks)
        paths.append(_write_atomic(out / f"{split}_{k:05d}.mcap", lambda p: write_ros2_episode(p, ep, layout=LAYOUT)))
        if progress:
            progress(k + 1, n)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m internvla_training sim-episodes",
                                 description="Writes expert episodes of the planar-arm reaching task (ROS 2 MCAP) "
                                             "and their embodiment.toml.")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--episodes", type=int, required=True, help="number of episodes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split", choices=SPLITS, default="train",
                    help="train: targets avoid the held-out bindings; heldout: targets are held-out bindings")
    ap.add_argument("--steps", type=int, default=EPISODE_STEPS, help="frames per episode (10 Hz)")
    args = ap.parse_args(argv)
    paths = generate_episodes(args.out, args.episodes, args.seed, args.split, args.steps,
                              progress=lambda k, n: print(f"\r{k}/{n} episodes", end="", file=sys.stderr))
    print(file=sys.stderr)
    size = sum(p.stat().st_size for p in paths)
    print(f"wrote {len(paths)} {args.split} episodes ({size / 1e6:.1f} MB) and embodiment.toml to {args.out}")
    return 0
