"""Training data from MCAP (internvla_training.data) on the planar-arm episodes
(internvla_training.sim.episodes): writing and reading round-trip (values, stamps, counts,
images), the same alignment as the Rust replay (through `internvla` and, with $INTERNVLA_BIN, the
CLI's dumped observations), bad episodes with errors naming the episode, topic and field,
grouped sampling's proportions, the fixed robot:VQA ratio, and stats.json the runtime loads."""

from __future__ import annotations

import collections
import dataclasses
import itertools
import json
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from internvla_training.data import (EmbodimentError, EpisodeDataset, EpisodeError, GroupedSampler, RobotVqaMix,
                                     SimVqaDataset, TrainingEmbodiment, compute_stats, normalize, unnormalize)
from internvla_training.data.dataset import FrameRef
from internvla_training.episodes import grid, write_ros2_episode, write_ros2_messages
from internvla_training.sim.scene import place_word
from internvla_training.sim.episodes import (EPISODE_STEPS, LAYOUT, TOPICS, embodiment_toml, episode_seed,
                                             expert_episode, generate_episodes)
from internvla_training.sim.plumbing import random_weight_bundle


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("sim_episodes")
    return out, generate_episodes(out, 3, seed=5) + generate_episodes(out, 1, seed=5, split="heldout")


@pytest.fixture(scope="module")
def dataset(episodes) -> EpisodeDataset:
    out, paths = episodes
    return EpisodeDataset.from_mcap(paths, out / "embodiment.toml")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory, dataset) -> Path:
    return random_weight_bundle(tmp_path_factory.mktemp("bundle") / "planar_arm_random", dataset)


def test_generation_is_reproducible(tmp_path, episodes):
    out, paths = episodes
    again = generate_episodes(tmp_path, 1, seed=5)
    assert again[0].read_bytes() == paths[0].read_bytes()
    assert (tmp_path / "embodiment.toml").read_text() == (out / "embodiment.toml").read_text() == embodiment_toml()
    assert [p.name for p in paths] == ["train_00000.mcap", "train_00001.mcap", "train_00002.mcap", "heldout_00000.mcap"]


def test_round_trip_values_stamps_counts_images(episodes, dataset):
    out, paths = episodes
    assert len(dataset.episodes) == 4 and len(dataset) == 4 * EPISODE_STEPS
    assert not dataset.skipped
    for k, (path, ep) in enumerate(zip(paths, dataset.episodes, strict=True)):
        split = "heldout" if path.name.startswith("heldout") else "train"
        index = 0 if split == "heldout" else k
        t0 = 1_700_000_000_000_000_000 + index * 100_000_000_000
        expected = expert_episode(episode_seed(5, index, split), split, t0_ns=t0)
        assert ep.stamps_ns.tolist() == grid(EPISODE_STEPS, 10.0, t0)
        np.testing.assert_array_equal(ep.states, np.stack([f.state for f in expected.frames]))
        np.testing.assert_array_equal(ep.actions, np.stack([f.action for f in expected.frames]))
        assert ep.instructions == [expected.instruction] * EPISODE_STEPS
        assert ep.metadata["episode"]["split"] == split
        for cam in ("top", "wrist"):
            for j in (0, EPISODE_STEPS // 2, EPISODE_STEPS - 1):  # PNG: lossless
                np.testing.assert_array_equal(ep.image(cam, j), expected.frames[j].images[TOPICS[cam]])
    heldout = dataset.episodes[3]
    assert heldout.metadata["episode"]["heldout_binding"] == "true"
    assert all(e.metadata["episode"]["heldout_binding"] == "false" for e in dataset.episodes[:3])


def test_samples_have_the_training_layout(dataset):
    ep = dataset.episodes[0]
    s = dataset[0]
    assert list(s["images"]) == ["top", "wrist"] and s["images"]["top"].shape == (224, 224, 3)
    assert s["state"].dtype == np.float32 and s["state"].shape == (2,)
    assert s["actions"].shape == (50, 2) and s["actions"].dtype == np.float32
    np.testing.assert_array_equal(s["actions"][:EPISODE_STEPS], ep.actions.astype(np.float32))
    # 40 recorded actions, then the last one repeated, marked as padding.
    np.testing.assert_array_equal(s["actions"][EPISODE_STEPS:], np.repeat(ep.actions[-1:], 10, 0).astype(np.float32))
    assert s["action_is_pad"].tolist() == [False] * EPISODE_STEPS + [True] * 10
    last = dataset[EPISODE_STEPS - 1]
    assert last["action_is_pad"].sum() == 49 and np.all(last["actions"] == last["actions"][0])
    assert s["video"].shape == (5, 224, 224, 3)
    assert s["video_is_pad"].tolist() == [False, False, False, False, True]
    np.testing.assert_array_equal(s["video"][1], ep.image("top", 12))
    assert (s["task"], s["episode"], s["frame"]) == (ep.instructions[0], "train_00000", 0)
    assert dataset.action_chunks().shape == (len(dataset), 50, 2)


def test_stats_layout_and_normalization(dataset):
    stats = compute_stats(dataset)
    assert list(stats) == ["planar_arm"] and list(stats["planar_arm"]) == ["observation.state", "action"]
    st = stats["planar_arm"]["observation.state"]
    states = np.concatenate([e.states for e in dataset.episodes])
    np.testing.assert_allclose(st["mean"], states.mean(0))
    np.testing.assert_allclose(st["std"], states.std(0))
    assert st["count"] == [len(states)] and set(st) == {"mean", "std", "min", "max", "q01", "q99", "count"}
    x = dataset[3]["state"]
    np.testing.assert_allclose(unnormalize(normalize(x, st), st), x, atol=1e-6)


def test_rust_replay_reads_the_episodes(episodes, dataset, bundle, tmp_path):
    internvla = pytest.importorskip("internvla")
    _, paths = episodes
    report = internvla.replay(paths[0], bundle, out=tmp_path / "replay.mcap", every=10, seed=0)
    m = report["metrics"]
    assert m["observations"] == len(dataset.episodes[0]) and m["skipped"] == {}
    assert m["chunks"] == 4 and m["nan_count"] == 0 and m["mse_mean_predictor"] > 0


def _broken_stamps_episode(path: Path) -> Path:
    """An expert episode with a late wrist frame (beyond max_skew), a missing state message and
    state stamps 30 ms late: the grid and the skip counts depend on the alignment rule."""
    ep = expert_episode(episode_seed(9, 0, "train"), "train")
    ep.frames[7].images.pop(TOPICS["wrist"])
    ep.frames[12].state = None
    ep.state = dataclasses.replace(ep.state, log_delay_ns=30_000_000)
    return write_ros2_episode(path, ep, layout=LAYOUT)


def test_alignment_rule_matches_the_runtime(tmp_path, bundle):
    internvla = pytest.importorskip("internvla")
    path = _broken_stamps_episode(tmp_path / "gaps.mcap")
    toml = tmp_path / "embodiment.toml"
    toml.write_text(embodiment_toml().replace('time = "header"', 'time = "log"'))
    ds = EpisodeDataset.from_mcap([path], toml)
    m = internvla.replay(path, bundle, embodiment=toml, out=tmp_path / "out.mcap", every=50, seed=0)["metrics"]
    assert m["observations"] == len(ds.episodes[0])
    assert m["skipped"] == dict(ds.skipped) and sum(ds.skipped.values()) > 0, ds.skipped


@pytest.mark.parametrize("case", ["expert", "gaps"])
def test_cli_replay_dumps_the_same_observations(internvla_bin, episodes, bundle, tmp_path, case):
    """`internvla infer --dump-observations` against the dataset, observation by observation: the
    same grid times, states, actions and instruction (and, with gaps, the same skipped times)."""
    if case == "expert":
        path, toml = episodes[1][1], bundle / "embodiment.toml"
    else:
        path, toml = _broken_stamps_episode(tmp_path / "gaps.mcap"), tmp_path / "log_time.toml"
        toml.write_text(embodiment_toml().replace('time = "header"', 'time = "log"'))
    ep = EpisodeDataset.from_mcap([path], toml).episodes[0]
    dump = tmp_path / "obs"
    subprocess.run([internvla_bin, "infer", str(path), "--bundle", str(bundle), "--embodiment", str(toml),
                    "--out", str(tmp_path / "out.mcap"), "--every", "50", "--dump-observations", str(dump)],
                   check=True, capture_output=True, text=True)
    dumped = [json.loads(f.read_text()) for f in sorted(dump.glob("obs_*.json"))]
    assert [o["stamp_ns"] for o in dumped] == ep.stamps_ns.tolist()
    for k, obs in enumerate(dumped):
        assert obs["instruction"] == ep.instructions[k]
        np.testing.assert_array_equal(np.float32(obs["state"]), ep.states[k].astype(np.float32))
        if ep.has_action[k]:
            np.testing.assert_array_equal(np.float32(obs["action"]), ep.actions[k].astype(np.float32))
        else:
            assert obs["action"] is None


# --------------------------------------------------------------------------------------- bad input

def _write(tmp_path: Path, name: str, edit) -> Path:
    ep = expert_episode(episode_seed(1, 0, "train"), "train", steps=12)
    edit(ep)
    return write_ros2_episode(tmp_path / name, ep, layout=LAYOUT)


def _toml(tmp_path: Path, text: str | None = None) -> Path:
    path = tmp_path / "embodiment.toml"
    path.write_text(text or embodiment_toml())
    return path


def test_missing_mapped_topic(tmp_path):
    path = _write(tmp_path, "no_wrist.mcap", lambda ep: [f.images.pop(TOPICS["wrist"]) for f in ep.frames])
    with pytest.raises(EpisodeError, match=r"episode .*no_wrist\.mcap: camera wrist: topic "
                                           r"/wrist_camera/image/compressed is not in the episode; its topics are"):
        EpisodeDataset.from_mcap([path], _toml(tmp_path))


def test_mismatched_action_widths(tmp_path):
    # The command topic publishes three joints with no names in the map: 3 values for a 2-dim action.
    def extra_joint(ep):
        ep.action = dataclasses.replace(ep.action, names=["shoulder", "elbow", "wrist"])
        for f in ep.frames:
            f.action = np.append(f.action, 0.0)
    path = _write(tmp_path, "wide.mcap", extra_joint)
    text = embodiment_toml().replace('[mcap.action]\ntopic = "/arm/joint_command"\nfield = "position"\n'
                                     'names = ["shoulder", "elbow"]', '[mcap.action]\ntopic = "/arm/joint_command"\n'
                                                                       'field = "position"')
    with pytest.raises(EpisodeError, match=r"wide\.mcap: topic /arm/joint_command \(sensor_msgs/msg/JointState\), "
                                           r"field position: action has 3 values .* the embodiment expects 2"):
        EpisodeDataset.from_mcap([path], _toml(tmp_path, text))
    # ... and an embodiment whose own widths disagree is refused before any episode is read.
    head = '[action]\nfeatures = ["action"]\n'
    bad = embodiment_toml().replace(head + "dim = 2", head + "dim = 3")
    with pytest.raises(EmbodimentError, match=r"action widths disagree: dim gives 3, delta gives 2"):
        TrainingEmbodiment.from_dict(tomllib.loads(bad), "bad.toml")


def test_empty_episode(tmp_path):
    path = write_ros2_messages(tmp_path / "empty.mcap", [])
    with pytest.raises(EpisodeError, match=r"empty\.mcap: the episode is empty: it has no messages \(the map expects "
                                           r"camera top: /top_camera/image/compressed.*state: /arm/joint_states "
                                           r"\(position\)"):
        EpisodeDataset.from_mcap([path], _toml(tmp_path))


@pytest.mark.parametrize("side, topic", [("state", "/arm/joint_states"), ("action", "/arm/joint_command")])
def test_nan_states_and_actions(tmp_path, side, topic):
    def poison(ep):
        setattr(ep.frames[4], side, np.array([1.0, np.nan]))
    path = _write(tmp_path, f"nan_{side}.mcap", poison)
    toml = _toml(tmp_path)
    with pytest.raises(EpisodeError, match=rf"nan_{side}\.mcap: topic {topic}, field position: {side}\[1\] is NaN "
                                           rf"or infinite at grid time \d+ \(frame 4\)"):
        EpisodeDataset.from_mcap([path], toml)
    # Opting into skipping counts what was dropped, by reason.
    ds = EpisodeDataset.from_mcap([path], toml, on_nonfinite="skip")
    assert dict(ds.skipped) == {f"{side}[1] is NaN or infinite": 1} and len(ds) == 11
    assert "1× " + f"{side}[1] is NaN or infinite" in ds.report()


def test_missing_recorded_actions_are_counted(tmp_path):
    path = _write(tmp_path, "gap.mcap", lambda ep: setattr(ep.frames[5], "action", None))
    ds = EpisodeDataset.from_mcap([path], _toml(tmp_path))
    assert len(ds) == 11 and dict(ds.skipped) == {"no recorded action within max_skew_ms": 1}
    chunk = ds[ds.index.index(FrameRef(0, 3))]  # frames 3, 4 recorded; 5 missing → pad from there
    assert chunk["action_is_pad"][:3].tolist() == [False, False, True]


# --------------------------------------------------------------------------------------- sampling

class _Frames:
    """A dataset stand-in with episodes of given lengths and sources (only what samplers read)."""

    def __init__(self, lengths: list[int], sources: list[str]):
        self.index = [FrameRef(e, k) for e, n in enumerate(lengths) for k in range(n)]
        self.sources = sources


def test_grouped_sampler_proportions():
    lengths, sources = [10, 40, 20, 5, 5], ["a", "a", "b", "b", "b"]
    data = _Frames(lengths, sources)
    sampler = GroupedSampler(data, {"a": 3.0, "b": 1.0}, gamma=0.5, num_samples=40_000, seed=1)
    p = sampler.probabilities(len(data.index))
    # P(episode) = P(source) · frames^γ / Σ_source frames^γ; frames uniform within.
    w = np.sqrt(lengths)
    p_episode = np.array([0.75 * w[0], 0.75 * w[1], 0.25 * w[2], 0.25 * w[3], 0.25 * w[4]])
    p_episode /= np.array([w[:2].sum()] * 2 + [w[2:].sum()] * 3)
    starts = np.cumsum([0] + lengths)
    np.testing.assert_allclose([p[starts[e]:starts[e + 1]].sum() for e in range(5)], p_episode)
    assert p.sum() == pytest.approx(1.0)
    draws = list(sampler)
    episode_of = np.repeat(np.arange(5), lengths)
    freq = np.bincount(episode_of[draws], minlength=5) / len(draws)
    np.testing.assert_allclose(freq, p_episode, atol=0.01)
    src = collections.Counter(sources[e] for e in episode_of[draws])
    assert src["a"] / len(draws) == pytest.approx(0.75, abs=0.01)
    again = GroupedSampler(data, {"a": 3.0, "b": 1.0}, gamma=0.5, num_samples=40_000, seed=1)
    assert list(again) == draws  # reproducible; another epoch is another draw
    again.set_epoch(1)
    assert list(again) != draws
    with pytest.raises(ValueError, match=r"sources \['b'\] have no weight"):
        GroupedSampler(data, {"a": 1.0})


def test_robot_vqa_mix_holds_the_ratio():
    mix = list(itertools.islice(RobotVqaMix(range(10_000), vqa_size=7, ratio=(4, 1), seed=0), 500))
    for cycle in range(100):
        kinds = [kind for kind, _ in mix[cycle * 5:(cycle + 1) * 5]]
        assert kinds.count("vqa") == 1
    robot = [i for kind, i in mix if kind == "robot"]
    assert robot == list(range(400))  # robot samples in the sampler's order, none skipped
    assert {i for kind, i in mix if kind == "vqa"} == set(range(7))


def test_sim_vqa_answers_match_the_scene():
    vqa = SimVqaDataset(40, seed=0)
    kinds = collections.Counter()
    for i in range(len(vqa)):
        s = vqa[i]
        assert s["mode"] == "vqa" and s["images"]["top"].shape == (224, 224, 3)
        q, blocks = s["task"], s["blocks"]
        if q.startswith("what colour is the block on the "):
            column = q.removeprefix("what colour is the block on the ").rstrip("?")
            assert [c for c, col, _ in blocks if col == column] == [s["answer"]]
        elif q.startswith("where is the "):
            colour = q.removeprefix("where is the ").removesuffix(" block?")
            assert [place_word(row, col) for c, col, row in blocks if c == colour] == [s["answer"]]  # "farleft"
        else:
            assert q == "how many blocks are on the table?" and s["answer"] == str(len(blocks))
        kinds[q.split(" ")[0]] += 1
    assert set(kinds) == {"what", "where", "how"}
    assert vqa[3]["answer"] == SimVqaDataset(40, seed=0)[3]["answer"]


def test_sim_vqa_block_count_and_question_filter():
    """`blocks` sets the scene's block count, `ask` keeps the questions that start with it."""
    vqa = SimVqaDataset(12, seed=1, blocks=(1, 1), ask="where is")
    for i in range(len(vqa)):
        s = vqa[i]
        assert len(s["blocks"]) == 1 and s["task"].startswith("where is the ")
        (colour, column, row), = s["blocks"]
        assert s["task"] == f"where is the {colour} block?" and s["answer"] == place_word(row, column)
    with pytest.raises(ValueError, match="no question starts with 'why'"):
        SimVqaDataset(1, ask="why")[0]


def test_sim_episodes_cli(tmp_path):
    import sys
    out = subprocess.run([sys.executable, "-m", "internvla_training", "sim-episodes", "--out", str(tmp_path),
                          "--episodes", "2", "--seed", "3", "--split", "heldout", "--steps", "12"],
                         check=True, capture_output=True, text=True)
    assert "wrote 2 heldout episodes" in out.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["embodiment.toml", "heldout_00000.mcap", "heldout_00001.mcap"]
    ds = EpisodeDataset.from_mcap([tmp_path], tmp_path / "embodiment.toml")
    assert len(ds) == 24 and all(ep.metadata["episode"]["heldout_binding"] == "true" for ep in ds.episodes)
    bad = subprocess.run([sys.executable, "-m", "internvla_training", "sim-episodes", "--out", str(tmp_path),
                          "--episodes", "1", "--split", "test"], capture_output=True, text=True)
    assert bad.returncode == 2 and "invalid choice: 'test'" in bad.stderr


def test_reads_the_panda_fixture_episode():
    """Another robot's recording (JPEG camera, joints published in another order, a CameraInfo
    topic the map does not use): values by the map's names, as the runtime reads them."""
    from internvla_training.episodes import fixture as fx
    ds = EpisodeDataset.from_mcap([fx.FIXTURE_DIR / "episode.mcap"], fx.FIXTURE_DIR / "embodiment.toml",
                                  video_offsets=())
    expected = fx.fixture_episode()
    ep = ds.episodes[0]
    assert len(ds) == fx.FRAMES and ep.stamps_ns.tolist() == expected.stamps()
    np.testing.assert_array_equal(ep.states, np.stack([f.state for f in expected.frames]))
    np.testing.assert_array_equal(ep.actions, np.stack([f.action for f in expected.frames]))
    assert ds[0]["images"]["image"].shape == (fx.HEIGHT, fx.WIDTH, 3) and ds[0]["task"] == fx.TASK
    assert ds[0]["actions"].shape == (50, 7)


def test_decoded_frames_are_cached_per_episode_and_read_only(episodes, dataset):
    """AlignedEpisode.image keeps decoded frames (LRU): the same array comes back, it cannot be
    written through, and two episodes never share an entry (the key is the episode's serial)."""
    a, b = dataset.episodes[0], dataset.episodes[1]
    assert a.serial != b.serial
    first = a.image("top", 3)
    assert a.image("top", 3) is first and not first.flags.writeable
    with pytest.raises(ValueError):
        first[0, 0, 0] = 0
    assert not np.array_equal(a.image("top", 0), b.image("top", 0))  # different scenes
    # A re-read episode (a new object) decodes its own frames, equal to the first reading.
    out, paths = episodes
    again = EpisodeDataset.from_mcap(paths[:1], out / "embodiment.toml").episodes[0]
    assert again.serial not in (a.serial, b.serial)
    np.testing.assert_array_equal(again.image("top", 3), first)


def test_demo_samples_label_the_target_place(dataset):
    """The demo's subtask label is the named block's place from the episode metadata; early frames
    are listed `weight` times; without metadata there is no subtask."""
    from internvla_training.train.demo import DemoSamples, place_subtask
    samples = DemoSamples(dataset, early=5, weight=3)
    meta = dataset.episodes[0].metadata["episode"]
    assert samples[0]["subtask"] == f"{meta['target_row']}{meta['target_column']}"  # one word: one token
    assert len(samples) == len(dataset) + 2 * 5 * len(dataset.episodes)
    assert samples[len(dataset)]["frame"] == 0 and samples[len(dataset)]["episode"] == "train_00000"
    assert "subtask" not in DemoSamples(dataset, subtask=False)[0]
    first = DemoSamples(dataset, first_frames=2)
    assert len(first) == 2 * len(dataset.episodes) and {first[i]["frame"] for i in range(len(first))} == {0, 1}
    with pytest.raises(ValueError, match="first-frames"):
        DemoSamples(dataset, first_frames=-1)
    quiet = DemoSamples(dataset, subtask_frames=3)  # the place labelled on frames 0-2, carried unlabelled after
    frames = [quiet[i] for i in range(len(quiet))]
    assert all(f["subtask"] for f in frames)
    assert {f["frame"] for f in frames if f.get("label_subtask", True)} == {0, 1, 2}
    with pytest.raises(ValueError, match="subtask-frames"):
        DemoSamples(dataset, subtask_frames=-1)
    assert place_subtask({}) is None and place_subtask({"episode": {"target_row": "far"}}) is None
    with pytest.raises(ValueError, match="early-weight"):
        DemoSamples(dataset, weight=0)
