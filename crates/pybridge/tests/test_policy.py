"""`internvla.Policy` on the committed bundles exported by the PyTorch reference
(tests/fixtures/policy/*/golden.safetensors): the golden observation and injected noise give the
golden actions ≤ 1e-4, the prompt ids exactly, and the taps are the named intermediates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _support import POLICY_CASES, max_abs

ACTION_TOL = 1e-4
PIXEL_TOL = 1e-5
TAP_TOL = 1e-4
HEADER_KEYS = ("sequence", "observation_stamp_ns", "dt", "horizon", "bundle_hash", "timings_ms", "warnings",
               "status", "violations", "end_effector")
STAGES = ("preprocess", "vision", "prefix", "foresight", "post", "safety", "total") + tuple(f"step_{k}" for k in range(10))


def test_module_is_the_installed_package(internvla):
    source = Path(__file__).resolve().parents[1] / "python"
    where = Path(internvla.__file__).resolve()
    assert source not in where.parents, f"internvla imported from the source tree ({where}), not the installed wheel"
    assert internvla._native.__file__.endswith((".so", ".pyd")), internvla._native.__file__


@pytest.mark.parametrize("case", POLICY_CASES)
def test_infer_matches_golden_actions(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    chunk = policy.infer(*g.observation(), noise=g.noise)
    assert chunk.actions_model.shape == (50, 32) and chunk.actions_model.dtype == np.float32
    assert chunk.actions.shape == (50, policy.action_dim) and chunk.actions.dtype == np.float32
    dm = max_abs(chunk.actions_model, g.tensors["actions.model"])
    da = max_abs(chunk.actions, g.tensors["actions.output"])
    assert dm <= ACTION_TOL and da <= ACTION_TOL, f"{case}: |Δ actions.model| {dm:.3e}, |Δ actions.output| {da:.3e}"


@pytest.mark.parametrize("case", POLICY_CASES)
def test_recomputed_foresight_matches_golden_too(internvla, goldens, case):
    g = goldens[case]
    policy = internvla.Policy.load(g.bundle, schedule=g.schedule, foresight="recompute")
    chunk = policy.infer(*g.observation(), noise=g.noise)
    assert max_abs(chunk.actions_model, g.tensors["actions.model"]) <= ACTION_TOL
    assert max_abs(chunk.actions, g.tensors["actions.output"]) <= ACTION_TOL


@pytest.mark.parametrize("case", POLICY_CASES)
def test_prepare_matches_golden_inputs(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    pre = policy.prepare(*g.observation())
    assert set(pre) >= {"ids", "pixel_values", "grid_thw", "positions", "image_blocks", "state", "slots"}, sorted(pre)
    assert pre["ids"].dtype == np.int64
    np.testing.assert_array_equal(pre["ids"], g.tensors["pre.prompt_ids"], err_msg=f"{case}: prompt ids")
    np.testing.assert_array_equal(pre["positions"], g.tensors["pre.positions"], err_msg=f"{case}: positions")
    np.testing.assert_array_equal(np.asarray(pre["grid_thw"]), g.tensors["pre.image_grid_thw"])
    pixels = np.concatenate(pre["pixel_values"], axis=0)
    assert max_abs(pixels, g.tensors["pre.pixel_values"]) <= PIXEL_TOL
    assert max_abs(pre["state"], g.tensors["pre.state_normalized"]) <= 1e-6
    assert len(pre["image_blocks"]) == len(g.meta["cameras"])
    assert list(pre["slots"]) == [g.meta["camera_slots"][c] for c in g.meta["cameras"]]


@pytest.mark.parametrize("case", POLICY_CASES)
def test_seed_replays_bit_for_bit(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    a = policy.infer(*g.observation(), seed=7)
    b = policy.infer(*g.observation(), seed=7)
    c = policy.infer(*g.observation(), seed=8)
    assert a.actions.tobytes() == b.actions.tobytes(), "the same seed must give the same bytes"
    assert a.actions_model.tobytes() == b.actions_model.tobytes()
    assert not np.array_equal(a.actions_model, c.actions_model), "different seeds gave the same chunk"
    assert b.header["sequence"] == a.header["sequence"] + 1 and c.header["sequence"] == a.header["sequence"] + 2


@pytest.mark.parametrize("case", POLICY_CASES)
def test_header(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    chunk = policy.infer(*g.observation(), seed=1, stamp_ns=1_234_567_890_123)
    header = chunk.header
    for key in HEADER_KEYS:
        assert key in header, f"header lacks {key!r}: {sorted(header)}"
    assert header["observation_stamp_ns"] == 1_234_567_890_123
    assert header["horizon"] == policy.horizon == 50
    assert header["bundle_hash"] == policy.bundle_hash and len(policy.bundle_hash) == 32
    assert isinstance(header["sequence"], int)
    # No [safety] table: only the always-on NaN gate, nothing to report.
    assert header["status"] == "ok" and sum(header["violations"].values()) == 0
    assert header["dt"] is None or isinstance(header["dt"], float)
    timings = header["timings_ms"]
    for stage in STAGES:
        assert stage in timings and timings[stage] >= 0, f"timings_ms lacks {stage!r}: {sorted(timings)}"
    assert timings["total"] >= timings["prefix"]
    missing = [c for c in policy.cameras if c not in g.meta["cameras"]]
    assert len(header["warnings"]) == len(missing), header["warnings"]
    for cam in missing:
        assert any(cam in w for w in header["warnings"]), header["warnings"]
    assert "ActionChunk(actions(50," in repr(chunk)


@pytest.mark.parametrize("case", POLICY_CASES)
def test_policy_properties(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    assert policy.state_dim == g.state.shape[0]
    assert policy.action_dim == g.tensors["actions.output"].shape[1]
    assert set(g.meta["cameras"]) <= set(policy.cameras)
    assert g.meta["embodiment"] in repr(policy)


@pytest.mark.parametrize("case", POLICY_CASES)
def test_taps_names_and_final_actions(policies, goldens, case):
    g, policy = goldens[case], policies[case]
    taps = policy.taps(*g.observation(), noise=g.noise)
    layer_types = g.layer_types()
    want = ["vision.merger", "embed", "norm", "suffix.foresight", "actions.model", "actions.output"]
    want += [f"layer.{i}{s}" for i in range(len(layer_types)) for s in ("", ".mixer")]
    want += [f"prefix.kv.{i}.{kv}" for i, t in enumerate(layer_types) if t == "full_attention"
             for kv in ("key", "value")]
    want += [f"step.{k}.{n}" for k in range(10) for n in ("t", "x", "time_embedding", "action_tokens", "velocity")]
    missing = [n for n in want if n not in taps]
    assert not missing, f"taps lack {missing}; have {sorted(taps)}"
    assert any(n.startswith("vision.") and n != "vision.merger" for n in taps), sorted(taps)
    assert not any(n.startswith("prefix.kv.") for n in set(taps) - set(want)), "K/V of a linear-attention layer"
    for name, value in taps.items():
        assert isinstance(value, np.ndarray) and value.dtype == np.float32, (name, type(value))
    chunk = policy.infer(*g.observation(), noise=g.noise)
    assert taps["actions.model"].tobytes() == chunk.actions_model.tobytes(), "taps and infer disagree"
    assert taps["actions.output"].tobytes() == chunk.actions.tobytes()
    np.testing.assert_array_equal(taps["step.0.x"], g.noise)


@pytest.mark.parametrize("case", POLICY_CASES)
def test_taps_match_golden_intermediates(policies, goldens, case):
    """Rust K/V are [P, kv_heads, head_dim]; the golden (transformers) layout is [kv_heads, P, head_dim]."""
    g, policy = goldens[case], policies[case]
    taps = policy.taps(*g.observation(), noise=g.noise)
    pairs = {"vision.merger": g.tensors["prefix.image_features"], "suffix.foresight": g.tensors["suffix.foresight"],
             "step.0.action_tokens": g.tensors["step.0.action_tokens"]}
    for name, value in g.tensors.items():
        if name.startswith("prefix.kv."):
            pairs[name] = value.transpose(1, 0, 2)
    for k in range(10):
        pairs[f"step.{k}.t"] = g.tensors[f"step.{k}.t"]
        pairs[f"step.{k}.x"] = g.tensors[f"step.{k}.x"]
        pairs[f"step.{k}.velocity"] = g.tensors[f"step.{k}.velocity"]
        pairs[f"step.{k}.time_embedding"] = g.tensors[f"suffix.time_embedding.{k}"]
    for name, want in pairs.items():
        d = max_abs(taps[name], want)
        assert d <= TAP_TOL, f"{case}: {name} |Δ| {d:.3e}"


def test_replay_on_a_loaded_policy_equals_the_bundle_replay(tmp_path):
    """Policy.replay and internvla.replay run the same path: identical outputs but the wall times."""
    import json

    import internvla

    root = Path(__file__).resolve().parents[3]
    bundle = root / "tests/fixtures/policy/tiny_a15_f32"
    episode = root / "tests/fixtures/episodes/panda_tiny/episode.mcap"
    embodiment = root / "tests/fixtures/episodes/panda_tiny/embodiment.toml"
    a = internvla.replay(episode, bundle, embodiment=embodiment, out=tmp_path / "a.internvla.mcap", seed=3)
    policy = internvla.Policy.load(bundle, embodiment=embodiment)
    b = policy.replay(episode, out=tmp_path / "b.internvla.mcap", seed=3)
    strip = lambda m: {k: v for k, v in m.items() if k not in ("latency_ms", "episode")}
    assert strip(a["metrics"]) == strip(b["metrics"])
    assert json.loads(a["metrics_path"].read_text())["mse"] == b["metrics"]["mse"]
    assert a["plot_path"].read_bytes() == b["plot_path"].read_bytes()
    with pytest.raises(internvla.AssetNotFoundError, match="episode"):
        policy.replay(tmp_path / "missing.mcap")
    with pytest.raises(internvla.InputError, match="every"):
        policy.replay(episode, every=0)
