"""The planar-arm reaching task (internvla_training.sim): the URDF is what the simulator obeys
(position limits, velocity limits, link lengths), forward kinematics matches poses computed by
hand, the expert solves the task within the limits, the held-out binding is never a training
target, the cameras show what they should, and the closed loop runs a policy through the Rust
runtime (`internvla`)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from internvla_training.sim import (BLOCK_SIZE, COLOURS, HELDOUT_BINDINGS, SUCCESS_RADIUS, URDF_PATH, PlanarArmSim, load_arm,
                                    sample_scene)
from internvla_training.sim.episodes import EPISODE_STEPS
from internvla_training.sim.sim import START_MIN_JOINT_TRAVEL
from internvla_training.sim.render import WRIST_TOOL_PIXEL, _to_top
from internvla_training.sim.scene import COLUMN_X, JITTER, ROW_Y, Block, Scene, places


def urdf_limits() -> dict[str, dict[str, float]]:
    """The <limit> of every revolute joint, read straight from the file (independent of sim.arm)."""
    root = ET.parse(URDF_PATH).getroot()
    return {j.get("name"): {k: float(j.find("limit").get(k)) for k in ("lower", "upper", "velocity", "effort")}
            for j in root.findall("joint") if j.get("type") == "revolute"}


def test_urdf_is_what_the_simulator_uses():
    arm, limits = load_arm(), urdf_limits()
    assert arm.joint_names == ["shoulder", "elbow"] == list(limits)
    np.testing.assert_array_equal(arm.lower, [limits[n]["lower"] for n in arm.joint_names])
    np.testing.assert_array_equal(arm.upper, [limits[n]["upper"] for n in arm.joint_names])
    np.testing.assert_array_equal(arm.velocity, [limits[n]["velocity"] for n in arm.joint_names])
    assert arm.link_lengths() == [0.40, 0.35]
    sim = PlanarArmSim(arm)
    np.testing.assert_allclose(sim.max_step, arm.velocity / 10.0)


@pytest.mark.parametrize("q, tool", [
    ((0.0, 0.0), (0.75, 0.0)),
    ((math.pi / 2, 0.0), (0.0, 0.75)),
    ((0.0, math.pi / 2), (0.40, 0.35)),
    ((math.pi / 2, math.pi / 2), (-0.35, 0.40)),
    ((math.pi / 4, math.pi / 2), (0.4 / math.sqrt(2) - 0.35 / math.sqrt(2), 0.4 / math.sqrt(2) + 0.35 / math.sqrt(2))),
])
def test_forward_kinematics_matches_hand_computed_poses(q, tool):
    arm = load_arm()
    np.testing.assert_allclose(arm.fk(q), tool, atol=1e-12)
    elbow = arm.points(q)[1]
    np.testing.assert_allclose(elbow, (0.4 * math.cos(q[0]), 0.4 * math.sin(q[0])), atol=1e-12)
    assert arm.tool_heading(q) == pytest.approx(q[0] + q[1])


def test_inverse_kinematics_reaches_every_place_within_limits():
    arm = load_arm()
    for column, row in places():
        for dx in (-JITTER, 0.0, JITTER):
            for dy in (-JITTER, 0.0, JITTER):
                target = (COLUMN_X[column] + dx, ROW_Y[row] + dy)
                q = arm.ik(target)
                assert q is not None and arm.within_limits(q), (column, row, dx, dy)
                np.testing.assert_allclose(arm.fk(q), target, atol=1e-9)
    assert arm.ik((2.0, 0.0)) is None  # out of reach


def test_position_limits_clamp_commands():
    sim = PlanarArmSim()
    sim.reset(0)
    arm = sim.arm
    for _ in range(60):
        sim.step(arm.upper + 5.0)
        assert np.all(sim.q <= arm.upper) and np.all(sim.q >= arm.lower)
    np.testing.assert_array_equal(sim.q, arm.upper)
    for _ in range(60):
        sim.step(arm.lower - 5.0)
        assert np.all(sim.q >= arm.lower)
    np.testing.assert_array_equal(sim.q, arm.lower)


def test_velocity_limit_per_step_and_exact_tracking_within_it():
    sim = PlanarArmSim()
    sim.reset(1)
    rng = np.random.default_rng(0)
    for _ in range(200):
        before = sim.q.copy()
        command = rng.uniform(sim.arm.lower - 1, sim.arm.upper + 1)
        sim.step(command)
        assert np.all(np.abs(sim.q - before) <= sim.max_step + 1e-12)
        target = np.clip(command, sim.arm.lower, sim.arm.upper)
        # Each joint either reached its (clamped) target or moved by exactly its velocity limit.
        reached = np.isclose(sim.q, target, atol=1e-12)
        full_speed = np.isclose(np.abs(sim.q - before), sim.max_step, atol=1e-12)
        assert np.all(reached | full_speed)


def test_bad_commands_are_refused():
    sim = PlanarArmSim()
    sim.reset(2)
    with pytest.raises(ValueError, match="NaN"):
        sim.step([np.nan, 1.0])
    with pytest.raises(ValueError, match="3 values, the arm has 2 joints"):
        sim.step([0.0, 1.0, 2.0])


def test_expert_solves_the_task_within_the_limits():
    sim = PlanarArmSim()
    steps = []
    for seed in range(30):
        sim.reset(seed, split="heldout" if seed % 3 == 0 else "train")
        assert not sim.success and sim.arm.within_limits(sim.q)
        assert np.max(np.abs(sim.q - sim.goal_joints())) >= START_MIN_JOINT_TRAVEL  # every episode moves
        for k in range(EPISODE_STEPS):
            command = sim.expert_command()
            assert sim.arm.within_limits(command)
            assert np.all(np.abs(command - sim.q) <= sim.max_step)  # never asks for more than the URDF allows
            sim.step(command)
            if sim.success:
                steps.append(k + 1)
                break
        else:
            pytest.fail(f"expert failed seed {seed}: distance {sim.target_distance():.3f} m")
    assert max(steps) <= EPISODE_STEPS - 5, steps  # reached with time to hold the pose


def test_heldout_binding_is_never_a_training_target():
    rng = np.random.default_rng(0)
    train = [sample_scene(rng, "train") for _ in range(1500)]
    assert not any(s.target_block.binding in HELDOUT_BINDINGS for s in train)
    # ... but its colour and its column are targets with other partners, and it appears as a distractor.
    for colour, column in HELDOUT_BINDINGS:
        assert any(s.target_block.colour == colour for s in train)
        assert any(s.target_block.column == column for s in train)
        assert any(b.binding == (colour, column) for s in train for b in s.blocks)
    heldout = [sample_scene(rng, "heldout") for _ in range(200)]
    assert all(s.heldout and s.instruction == f"reach the {s.target_block.colour} block" for s in heldout)
    for s in train + heldout:
        assert 2 <= len(s.blocks) <= 3
        assert len({b.colour for b in s.blocks}) == len(s.blocks)  # the named colour is unambiguous
        assert len({(b.column, b.row) for b in s.blocks}) == len(s.blocks)


def test_cameras_show_the_blocks_and_follow_the_arm():
    sim = PlanarArmSim()
    scene = Scene((Block("red", "left", "far", (COLUMN_X["left"], ROW_Y["far"])),
                   Block("blue", "right", "near", (COLUMN_X["right"], ROW_Y["near"]))), target=1)
    obs = sim.reset(scene=scene, q0=(1.6, 2.5))
    for name, img in obs.images.items():
        assert img.shape == (224, 224, 3) and img.dtype == np.uint8, name
    u, v = (round(c) for c in _to_top(scene.blocks[0].xy))
    assert tuple(obs.images["top"][v, u]) == COLOURS["red"]  # the arm does not cover it
    # Put the tool over the blue block: the wrist camera sees blue under the tool.
    q = sim.arm.ik(scene.blocks[1].xy)
    obs = sim.reset(scene=scene, q0=q)
    assert sim.success and sim.target_distance() < 1e-9
    u, v = (round(c) for c in WRIST_TOOL_PIXEL)
    patch = obs.images["wrist"][v - 20:v - 8, u - 20:u + 20].reshape(-1, 3)
    blue = np.all(np.abs(patch.astype(int) - COLOURS["blue"]) <= 2, axis=1)
    assert blue.mean() > 0.5
    # The wrist view turns with the last link.
    other = sim.reset(scene=scene, q0=q + np.array([0.0, -0.4])).images["wrist"]
    assert np.abs(other.astype(int) - obs.images["wrist"].astype(int)).mean() > 5


def test_blocks_fall_inside_one_cell_of_a_4x4_token_grid():
    """Every block, jitter included, lies inside one 56-px cell of the top image (see render.py)."""
    from internvla_training.sim.render import IMAGE_SIZE, TOP_SPAN
    cell, half = IMAGE_SIZE / 4, (BLOCK_SIZE / 2 + JITTER) * IMAGE_SIZE / TOP_SPAN
    for column, row in places():
        u, v = _to_top((COLUMN_X[column], ROW_Y[row]))
        assert (u % cell, v % cell) == (cell / 2, cell / 2), (column, row, u, v)
        assert half < cell / 2


def test_success_radius_is_the_block():
    assert SUCCESS_RADIUS <= 0.06 + 1e-12
    sim = PlanarArmSim()
    sim.reset(3)
    goal = sim.goal_joints()
    sim.reset(scene=sim.scene, q0=goal)
    assert sim.success


def test_non_planar_urdf_is_refused(tmp_path):
    text = URDF_PATH.read_text().replace('<axis xyz="0 0 1"/>\n    <limit lower="0.05"',
                                         '<axis xyz="0 1 0"/>\n    <limit lower="0.05"')
    bad = tmp_path / "bad.urdf"
    bad.write_text(text)
    with pytest.raises(ValueError, match="joint elbow: axis .* is not ±z"):
        load_arm(bad)
    no_limit = tmp_path / "no_limit.urdf"
    shoulder_limit = '<limit lower="-0.8" upper="2.4" velocity="1.2" effort="30"/>'
    no_limit.write_text(URDF_PATH.read_text().replace(shoulder_limit, ""))
    with pytest.raises(ValueError, match="joint shoulder: a revolute joint needs <limit"):
        load_arm(no_limit)


# ------------------------------------------------------------------------------------ closed loop

def test_closed_loop_executor_with_the_expert(tmp_path):
    from internvla_training import closed_loop
    summary = closed_loop.run(None, trials=10, seed=0, policy="expert", executed_horizon=10,
                              strip=tmp_path / "strip.png", video=tmp_path / "trial.gif")
    assert summary["success_rate"] == 1.0 and summary["heldout_binding_success_rate"] == 1.0
    assert summary["heldout_binding_trials"] == 2 and summary["train_binding_trials"] == 8
    trials = summary["per_trial"]
    assert [t["heldout_binding"] for t in trials] == [False, False, False, False, True] * 2
    assert all(t["inferences"] == math.ceil(t["steps"] / 10) for t in trials)
    assert summary["mean_steps_to_success"] == pytest.approx(np.mean([t["steps"] for t in trials]))
    assert sum(g["trials"] for g in summary["success_by_place"].values()) == 10
    assert all(g["success_rate"] == 1.0 for g in summary["success_by_colour"].values())
    from PIL import Image
    with Image.open(tmp_path / "strip.png") as strip:
        assert strip.height == 2 * 224 + 18 and strip.width % 224 == 0
    with Image.open(tmp_path / "trial.gif") as gif:
        assert gif.n_frames == trials[0]["steps"] + 1
    # Trials are seeded: the same seed gives the same scenes, another seed others.
    again = closed_loop.run(None, trials=10, seed=0, policy="expert", executed_horizon=10)
    assert [t["seed"] for t in again["per_trial"]] == [t["seed"] for t in trials]
    assert closed_loop.trial_seed(1, 0) != closed_loop.trial_seed(0, 0)


def test_closed_loop_runs_the_rust_policy(tmp_path):
    pytest.importorskip("internvla")
    import json
    import subprocess
    import sys

    from internvla_training.data import EpisodeDataset
    from internvla_training.sim.episodes import generate_episodes
    from internvla_training.sim.plumbing import random_weight_bundle
    paths = generate_episodes(tmp_path / "eps", 2, seed=0)
    dataset = EpisodeDataset.from_mcap(paths, tmp_path / "eps" / "embodiment.toml")
    bundle = random_weight_bundle(tmp_path / "bundle", dataset)
    out = subprocess.run([sys.executable, "-m", "internvla_training", "closed-loop", "--bundle", str(bundle),
                          "--trials", "5", "--seed", "0", "--max-steps", "8", "--executed-horizon", "4", "--json",
                          "--strip", str(tmp_path / "strip.png")], check=True, capture_output=True, text=True)
    summary = json.loads(out.stdout)
    for key in ("success_rate", "heldout_binding_success_rate", "trials", "mean_steps_to_success"):
        assert key in summary
    assert summary["trials"] == 5 and summary["heldout_binding_trials"] == 1 and summary["policy"] == "internvla"
    assert all(t["inferences"] == 2 or t["success"] for t in summary["per_trial"])
    assert (tmp_path / "strip.png").is_file()


def test_closed_loop_cli_bad_bundle(tmp_path):
    pytest.importorskip("internvla")
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "internvla_training", "closed-loop", "--bundle", str(tmp_path / "nope"),
                          "--trials", "1", "--json"], capture_output=True, text=True)
    assert out.returncode == 2 and "closed-loop:" in out.stderr and "nope" in out.stderr, out.stderr
    assert out.stdout == ""


def test_closed_loop_mean_action_baseline(tmp_path):
    from internvla_training import closed_loop
    from internvla_training.data import EpisodeDataset
    from internvla_training.sim.episodes import generate_episodes
    from internvla_training.sim.plumbing import random_weight_bundle
    paths = generate_episodes(tmp_path / "eps", 3, seed=0)
    dataset = EpisodeDataset.from_mcap(paths, tmp_path / "eps" / "embodiment.toml")
    bundle = random_weight_bundle(tmp_path / "bundle", dataset)
    summary = closed_loop.run(bundle, trials=5, seed=0, policy="mean", executed_horizon=10, max_steps=20)
    assert summary["policy"] == "mean_action" and summary["trials"] == 5
    # Holding one pose reaches a block only when it happens to lie under that pose.
    assert summary["success_rate"] <= 0.4
    assert all(t["inferences"] == 2 or t["success"] for t in summary["per_trial"])


def test_closed_loop_stops_a_trial_on_non_finite_commands():
    from internvla_training import closed_loop

    class NanPolicy:
        state_dim = action_dim = 2
        horizon = 50
        cameras = ["top", "wrist"]

        def infer(self, images, state, task, seed=None):
            class Chunk:
                actions = np.full((50, 2), np.nan, np.float32)
            return Chunk()

    summary = closed_loop.run(None, trials=2, seed=0, policy=NanPolicy(), executed_horizon=5)
    assert summary["success_rate"] == 0.0
    assert all(t["steps"] == 0 and "commanded [nan, nan] at step 0" in t["error"] for t in summary["per_trial"])


def test_scene_block_counts():
    """`blocks=(lo, hi)` bounds the blocks per scene; the default draw is unchanged (same scenes for
    the same seed); (1, 1) leaves only the target, also for the held-out split."""
    from internvla_training.sim.scene import BLOCKS, sample_scene
    for seed in range(20):
        default = sample_scene(np.random.default_rng(seed))
        assert sample_scene(np.random.default_rng(seed), "train", BLOCKS) == default
        assert 2 <= len(default.blocks) <= 3
        for split in ("train", "heldout"):
            single = sample_scene(np.random.default_rng(seed), split, (1, 1))
            assert len(single.blocks) == 1 and single.target == 0
            assert single.heldout == (split == "heldout")
    for bad in ((0, 2), (3, 2), (1, 5)):
        with pytest.raises(ValueError, match="blocks"):
            sample_scene(np.random.default_rng(0), "train", bad)
