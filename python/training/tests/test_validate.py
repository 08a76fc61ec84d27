"""`python -m internvla_training validate`: the Rust module (`internvla`, installed in this venv) against
the PyTorch reference, tap by tap, on both committed bundles (their golden observation, the views
written to PNG here) and on a bundle exported here by `a15.create_bundle` that no Rust test has seen:
float32 storage (exact rotary), three cameras (every view slot), 5 layers [L,F,L,L,F] in both stacks,
GQA 6 over 2 kv heads, GDN Hk 2 / Hv 4 with Dk 16 / Dv 24, the released processor settings (224 → 64
tokens per view), expert hidden 48, an 8-dim arm with end-effector control, loaded with its VLM assets
and its embodiment from other places (--vlm, --embodiment). Every tap and the actions must be ≤ 1e-4.

The module is installed by scripts/test-pybridge.sh (into $INTERNVLA_PYTHON). Outside CI the tests skip
when `import internvla` fails; with CI=true they fail instead, so CI cannot pass by skipping.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from internvla_training import a15
from internvla_training import validate
from internvla_training.environment import FIXTURES

try:
    import internvla  # noqa: F401
except ImportError as e:  # pragma: no cover - depends on the environment
    reason = (f"the Rust module `internvla` is not installed in {sys.executable} ({e}); "
              "install it with `pip install ./crates/pybridge` (scripts/test-pybridge.sh does)")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {reason}", pytrace=False)
    pytest.skip(reason, allow_module_level=True)

BUDGET = 1e-4
TIMEOUT_S = 600
TOKENIZER_SOURCES = [FIXTURES / "tokenize" / "qwen_tiny", FIXTURES / "policy" / "tiny_a15_bf16" / "vlm"]
L, F = a15.LINEAR, a15.FULL


def run_validate(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "internvla_training", "validate", *args], capture_output=True,
                          text=True, timeout=TIMEOUT_S)


def state_arg(state) -> str:
    return ",".join(repr(float(v)) for v in state)


def write_png(path: Path, img: np.ndarray) -> Path:
    Image.fromarray(img).save(path)
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), img), "PNG round trip changed the pixels"
    return path


def read_golden(bundle: Path) -> tuple[dict, dict[str, np.ndarray]]:
    import safetensors.numpy

    return json.loads((bundle / "golden.json").read_text()), safetensors.numpy.load_file(
        str(bundle / "golden.safetensors"))


def check_report(result: subprocess.CompletedProcess, report_path: Path, label: str) -> dict:
    assert result.returncode == 0, (f"{label}: validate exited {result.returncode}\n{result.stdout}\n"
                                    f"{result.stderr[-3000:]}")
    report = json.loads(report_path.read_text())
    taps = {row["name"]: row for row in report["taps"]}
    over = [(n, r["max_abs_diff"]) for n, r in taps.items() if not r["ok"]]
    assert not over and report["ok"] and report["first_over_budget"] is None, f"{label}: over budget {over}"
    for name in ("input.prompt_ids", "vision.merger", "embed", "norm", "suffix.foresight", "actions.model",
                 "actions.output", "step.0.velocity", "step.9.velocity"):
        assert name in taps, f"{label}: no {name} row; rows {sorted(taps)}"
    assert any(n.startswith("prefix.kv.") for n in taps), f"{label}: no prefix K/V rows"
    for name, row in taps.items():
        if not row["exact"]:
            assert row["max_abs_diff"] <= BUDGET, f"{label}: {name} |Δ| {row['max_abs_diff']:.3e}"
    assert "all" in result.stdout and "taps within" in result.stdout, result.stdout
    return report


@pytest.mark.parametrize("case,extra", [("tiny_a15_f32", ["--schedule", "exact", "--foresight", "recompute"]),
                                        ("tiny_a15_bf16", [])])
def test_fixture_bundles(tmp_path, case, extra):
    bundle = FIXTURES / "policy" / case
    meta, golden = read_golden(bundle)
    args = ["--bundle", str(bundle)]
    for i, cam in enumerate(meta["cameras"]):
        args += ["--image", f"{cam}={write_png(tmp_path / f'{cam}.png', golden[f'input.view.{i}'])}"]
    np.save(tmp_path / "noise.npy", golden["input.noise"])
    report_path = tmp_path / "report.json"
    args += ["--state", state_arg(golden["input.state"]), "--task", meta["task"], "--noise",
             str(tmp_path / "noise.npy"), "--json", str(report_path), *extra]
    report = check_report(run_validate(args), report_path, case)
    kv_layers = [i for i, t in enumerate(meta["shapes"]["vlm_text"]["layer_types"]) if t == "full_attention"]
    rows = {r["name"]: r for r in report["taps"]}
    for i in kv_layers:
        assert rows[f"prefix.kv.{i}.key"]["shape"][0] == meta["shapes"]["prompt_len"], "Rust K/V are [P, kv, hd]"
    if extra:  # the golden's own settings: the reference run is the golden run
        assert report["info"]["schedule"] == meta["options"]["schedule"]


# ---- a bundle exported here


SEED = 9413
CAMERAS = ["top", "side", "wrist"]
RENAMED = {"top": "overhead", "side": "left", "wrist": "gripper_cam"}
IMAGE_SIZES_HW = {"top": (190, 250), "side": (231, 143), "wrist": (97, 131)}
TASK = "put the spoon in the cup"


def build_spec() -> a15.BundleSpec:
    rng = np.random.default_rng(SEED)

    def stats(mean_range, std_range, n, spread):
        mean, std = rng.uniform(*mean_range, n), rng.uniform(*std_range, n)
        return {"mean": mean.tolist(), "std": std.tolist(), "min": (mean - spread * std).tolist(),
                "max": (mean + spread * std).tolist(), "q01": (mean - 2 * std).tolist(),
                "q99": (mean + 2 * std).tolist()}

    state, action = stats((-0.4, 0.4), (0.1, 0.6), 8, 3.0), stats((-0.02, 0.02), (0.01, 0.1), 8, 2.0)
    state["mean"][7], state["std"][7] = 0.5, 0.3
    action["mean"][7], action["std"][7] = 0.5, 0.35
    embodiment = a15.Embodiment(
        name="arm_check", robot="arm8", control_mode="end_effector", normalization="mean_std", cameras=CAMERAS,
        state_features=["observation.state"], state_reorder=[0, 1, 2, 3, 4, 5, 6, 9],
        action_features=["action"], action_reorder=[0, 1, 2, 3, 4, 5, 6, 9],
        action_delta=[True] * 7 + [False], action_gripper=[7], clip_to_stats=False)
    return a15.BundleSpec(
        seed=SEED,
        text=dict(vocab_size=710, hidden_size=96, intermediate_size=176, num_hidden_layers=5,
                  layer_types=[L, F, L, L, F], num_attention_heads=6, num_key_value_heads=2, head_dim=24,
                  linear_num_key_heads=2, linear_num_value_heads=4, linear_key_head_dim=16,
                  linear_value_head_dim=24, linear_conv_kernel_dim=4, rms_norm_eps=1e-6, tie_word_embeddings=True,
                  max_position_embeddings=32768,
                  rope_parameters=dict(rope_type="default", rope_theta=500_000.0, partial_rotary_factor=0.5,
                                       mrope_section=[2, 2, 2], mrope_interleaved=True)),
        vision=dict(depth=1, hidden_size=32, intermediate_size=48, num_heads=2, patch_size=16, temporal_patch_size=2,
                    spatial_merge_size=2, out_hidden_size=96, num_position_embeddings=144,
                    hidden_act="gelu_pytorch_tanh"),
        processor=dict(size={"shortest_edge": 65536, "longest_edge": 16777216}, patch_size=16,
                       temporal_patch_size=2, merge_size=2),
        expert_hidden=48, expert_intermediate=80, dtype="float32", embodiment=embodiment,
        stats={"arm8": {"observation.state": state, "action": action}})


def camera_frame(seed: int, hw: tuple[int, int]) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    h, w = hw
    yy, xx = torch.linspace(0, 1, h)[:, None, None], torch.linspace(0, 1, w)[None, :, None]
    smooth = 0.5 + 0.5 * torch.sin(5 * yy + 3 * xx + torch.tensor([0.3, 1.9, 3.7]))
    return ((0.7 * smooth + 0.3 * torch.rand((h, w, 3), generator=g)).clamp(0, 0.999) * 256).to(torch.uint8).numpy()


def tokenizer_source() -> Path:
    for path in TOKENIZER_SOURCES:
        if (path / "tokenizer.json").exists():
            return path
    raise FileNotFoundError(f"no tokenizer assets in {TOKENIZER_SOURCES}")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """The exported bundle split in three places: weights (no vlm/), VLM assets, an embodiment whose
    cameras are renamed."""
    root = tmp_path_factory.mktemp("validate_fresh")
    spec = build_spec()
    policy = a15.create_bundle(spec, root / "exported", tokenizer_source())
    bundle = root / "weights"
    shutil.copytree(root / "exported", bundle, ignore=shutil.ignore_patterns("vlm", "embodiment.toml"))
    text = (root / "exported" / "embodiment.toml").read_text()
    for old, new in RENAMED.items():
        text = text.replace(f'"{old}"', f'"{new}"')
    (root / "renamed.toml").write_text(text)
    images = {RENAMED[c]: write_png(root / f"{c}.png", camera_frame(SEED + 1 + k, IMAGE_SIZES_HW[c]))
              for k, c in enumerate(CAMERAS)}
    st = a15.feature_stats(spec.stats, "arm8", ["observation.state"])
    z = np.array([0.3, -1.2, 2.1, -0.4, 1.6, 0.8, -2.4, 0.2], dtype=np.float32)
    state = (st["mean"] + z * st["std"]).astype(np.float32)
    args = ["--bundle", str(bundle), "--vlm", str(root / "exported" / "vlm"), "--embodiment",
            str(root / "renamed.toml"), "--state", state_arg(state), "--task", TASK]
    for name, path in images.items():
        args += ["--image", f"{name}={path}"]
    return {"root": root, "args": args, "policy": policy}


def test_fresh_bundle(fresh, tmp_path):
    report_path = tmp_path / "report.json"
    result = run_validate([*fresh["args"], "--seed", "21", "--json", str(report_path)])
    report = check_report(result, report_path, "fresh bundle")
    rows = {r["name"]: r for r in report["taps"]}
    assert rows["vision.merger"]["shape"] == [3 * 64, 96], "three views of 64 tokens"
    assert sorted(n for n in rows if n.startswith("prefix.kv.")) == [
        "prefix.kv.1.key", "prefix.kv.1.value", "prefix.kv.4.key", "prefix.kv.4.value"]
    assert rows["actions.output"]["shape"] == [50, 8]
    assert report["info"]["cameras"] == list(RENAMED.values())


def test_over_budget_exits_non_zero_and_names_the_first_tap(fresh, tmp_path, capsys):
    report_path = tmp_path / "report.json"
    code = validate.main([*fresh["args"], "--seed", "21", "--budget", "1e-30", "--json", str(report_path)])
    out = capsys.readouterr().out
    report = json.loads(report_path.read_text())
    assert code == validate.EXIT_OVER_BUDGET and not report["ok"]
    first = report["first_over_budget"]
    assert first is not None and f"first tap over budget: {first}" in out, out
    order = [r["name"] for r in report["taps"]]
    assert all(r["ok"] for r in report["taps"][:order.index(first)]), "an earlier tap was over budget"


def test_bad_observation_is_an_error_exit(fresh, capsys):
    args = list(fresh["args"])
    args[args.index("--task") - 1] = "1,2,3"  # the --state value
    code = validate.main(args)
    err = capsys.readouterr().err
    assert code == validate.EXIT_ERROR and "state" in err, err
