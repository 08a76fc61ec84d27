"""`internvla act` (the Rust CLI) against the PyTorch reference policy on a fresh random bundle.

The bundle is exported here, in a temporary directory, by `a15.create_bundle`, and differs from
every committed fixture (its own seed and shapes): 6 layers [L,L,F,L,L,F] in both stacks, GQA 4 over
1 kv head, GDN Hk 2 / Hv 6 with Dk 12 / Dv 20, rope_theta 1e6, a vision tower with the released patch
16 and the released processor settings (224 → 256, 64 tokens per view), expert hidden 40, bf16 storage
(bf16-rounded rotary), a 12-dim two-arm embodiment reordered into 32 slots with delta joints, clip to
stats and two gripper dims. The camera frames are two odd-sized PNG files.

CLI contract:
    internvla act --bundle DIR --image NAME=PATH [--image NAME=PATH …] --state v1,v2,… --task TEXT
                  [--noise FILE.npy | --seed S] [--schedule accumulated|exact] [--precision f32|bf16]
                  [--vlm DIR] --out FILE.json
NAME is a camera of the bundle's embodiment; --noise is a float32 [50, 32] .npy. The JSON output is
{"actions": [[D_raw floats] × 50], "actions_model": [[32 floats] × 50], "header": {"sequence": int,
"observation_stamp_ns": int | null, "dt": float | null, "horizon": 50, "bundle_hash": str,
"timings_ms": {…}}}. The VLM assets are read from DIR/vlm unless --vlm says otherwise.

The binary is $INTERNVLA_BIN (scripts/test.sh sets it); the tests skip only when it is unset.
Run this file directly (`python python/training/tests/test_act_cli.py`) to exercise the reference alone.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from internvla_training import a15
from internvla_training.environment import FIXTURES, check_versions, configure_torch

TOKENIZER_SOURCES = [FIXTURES / "tokenize" / "qwen_tiny", FIXTURES / "policy" / "tiny_a15_bf16" / "vlm"]
SEED = 9313
NOISE_SEED = 9314
ACTION_TOL = 1e-4
NOISE_FLOOR_MAX = 2e-5  # reference vs float64: the reference itself must be this good
CLI_TIMEOUT_S = 600
CAMERAS = ["front", "wrist_left"]
IMAGE_SIZES_HW = {"front": (171, 229), "wrist_left": (245, 133)}
TASK = "stack the green block on the yellow one"
L, F = a15.LINEAR, a15.FULL


def build_spec() -> a15.BundleSpec:
    rng = np.random.default_rng(SEED)

    def stats(mean_range, std_range, n, spread):
        mean, std = rng.uniform(*mean_range, n), rng.uniform(*std_range, n)
        return {"mean": mean.tolist(), "std": std.tolist(), "min": (mean - spread * std).tolist(),
                "max": (mean + spread * std).tolist(), "q01": (mean - 2 * std).tolist(),
                "q99": (mean + 2 * std).tolist()}

    state, action = stats((-0.5, 0.5), (0.2, 0.8), 12, 3.0), stats((-0.03, 0.03), (0.02, 0.2), 12, 1.8)
    for g in (5, 11):
        state["mean"][g], state["std"][g] = 0.5, 0.25
        action["mean"][g], action["std"][g] = 0.45, 0.4
    embodiment = a15.Embodiment(
        name="dual_arm_check", robot="dual_ur5", control_mode="joint", normalization="mean_std", cameras=CAMERAS,
        state_features=["observation.state"], state_reorder=[0, 1, 2, 3, 4, 6, 8, 9, 10, 11, 12, 14],
        action_features=["action"], action_reorder=[0, 1, 2, 3, 4, 6, 8, 9, 10, 11, 12, 14],
        action_delta=[True] * 5 + [False] + [True] * 5 + [False], action_gripper=[5, 11], clip_to_stats=True)
    return a15.BundleSpec(
        seed=SEED,
        text=dict(vocab_size=720, hidden_size=80, intermediate_size=160, num_hidden_layers=6,
                  layer_types=[L, L, F, L, L, F], num_attention_heads=4, num_key_value_heads=1, head_dim=24,
                  linear_num_key_heads=2, linear_num_value_heads=6, linear_key_head_dim=12,
                  linear_value_head_dim=20, linear_conv_kernel_dim=4, rms_norm_eps=1e-6, tie_word_embeddings=True,
                  max_position_embeddings=32768,
                  rope_parameters=dict(rope_type="default", rope_theta=1_000_000.0, partial_rotary_factor=0.5,
                                       mrope_section=[2, 2, 2], mrope_interleaved=True)),
        vision=dict(depth=2, hidden_size=16, intermediate_size=32, num_heads=2, patch_size=16, temporal_patch_size=2,
                    spatial_merge_size=2, out_hidden_size=80, num_position_embeddings=144,
                    hidden_act="gelu_pytorch_tanh"),
        processor=dict(size={"shortest_edge": 65536, "longest_edge": 16777216}, patch_size=16,
                       temporal_patch_size=2, merge_size=2),
        expert_hidden=40, expert_intermediate=72, dtype="bfloat16", embodiment=embodiment,
        stats={"dual_ur5": {"observation.state": state, "action": action},
               "other_robot": {"observation.state": stats((0, 1), (1, 2), 12, 3.0),
                               "action": stats((0, 1), (1, 2), 12, 3.0)}})


def camera_png(path: Path, seed: int, hw: tuple[int, int]) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    h, w = hw
    yy, xx = torch.linspace(0, 1, h)[:, None, None], torch.linspace(0, 1, w)[None, :, None]
    smooth = 0.5 + 0.5 * torch.cos(7 * yy - 4 * xx + torch.tensor([0.0, 1.5, 3.0]))
    img = ((0.6 * smooth + 0.4 * torch.rand((h, w, 3), generator=g)).clamp(0, 0.999) * 256).to(torch.uint8).numpy()
    Image.fromarray(img).save(path)
    back = np.asarray(Image.open(path).convert("RGB"))
    assert np.array_equal(back, img), "PNG round trip changed the pixels"
    return back


def tokenizer_source() -> Path:
    for path in TOKENIZER_SOURCES:
        if (path / "tokenizer.json").exists():
            return path
    raise FileNotFoundError(f"no tokenizer assets in {TOKENIZER_SOURCES}")


class Reference:
    """The exported bundle, the camera PNGs, the noise file and the reference answers."""

    def __init__(self, root: Path):
        check_versions()
        configure_torch()
        spec = build_spec()
        self.root = root
        self.bundle = root / "bundle"
        self.policy = a15.create_bundle(spec, self.bundle, tokenizer_source())
        self.images = {name: root / f"{name}.png" for name in CAMERAS}
        views = {name: camera_png(self.images[name], SEED + 10 + k, IMAGE_SIZES_HW[name])
                 for k, name in enumerate(CAMERAS)}
        st = a15.feature_stats(spec.stats, "dual_ur5", ["observation.state"])
        z = np.array([0.4, -1.1, 2.2, -0.3, 1.7, 0.6, -2.5, 0.9, -0.2, 3.4, -3.3, -0.5], dtype=np.float32)
        self.state = (st["mean"] + z * st["std"]).astype(np.float32)
        self.obs = a15.Observation(views=views, state=self.state, task=TASK)
        self.noise = torch.randn((50, 32), generator=torch.Generator().manual_seed(NOISE_SEED), dtype=torch.float32)
        self.noise_path = root / "noise.npy"
        np.save(self.noise_path, self.noise.numpy())
        self.pre = self.policy.prepare(self.obs)
        self.results = {s: self.policy.sample_actions(self.pre, self.noise, s) for s in ("accumulated", "exact")}
        with a15.float64_reference(self.policy) as twin:
            ref64 = twin.sample_actions(self.pre, self.noise, "accumulated", dtype=torch.float64)
        got = self.results["accumulated"]
        self.noise_floor = max(float(np.abs(got["actions_model"].double().numpy() - ref64["actions_model"].numpy()).max()),
                               float(np.abs(got["actions"].astype(np.float64) - ref64["actions"]).max()))
        assert self.noise_floor <= NOISE_FLOOR_MAX, f"reference is {self.noise_floor:.2e} from float64"

    def state_arg(self, state=None) -> str:
        values = self.state if state is None else state
        return ",".join(repr(float(v)) for v in values)


@pytest.fixture(scope="module")
def reference(internvla_bin, tmp_path_factory) -> Reference:
    return Reference(tmp_path_factory.mktemp("a15"))


def run_act(binary: str, ref: Reference, out: Path, *, images: dict | None = None, state: str | None = None,
            extra: list[str] | None = None, bundle: Path | None = None) -> subprocess.CompletedProcess:
    cmd = [binary, "act", "--bundle", str(bundle or ref.bundle)]
    for name, path in (images or ref.images).items():
        cmd += ["--image", f"{name}={path}"]
    # `--state=…` (one argv item): the first value may be negative, which a parser could take for a flag
    cmd += [f"--state={state if state is not None else ref.state_arg()}", "--task", TASK, "--out", str(out)]
    cmd += extra if extra is not None else ["--noise", str(ref.noise_path)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)


def read_output(path: Path) -> dict:
    doc = json.loads(path.read_text())
    assert set(doc) >= {"actions", "actions_model", "header"}, f"output keys {sorted(doc)}"
    header = doc["header"]
    for key in ("sequence", "observation_stamp_ns", "dt", "horizon", "bundle_hash", "timings_ms"):
        assert key in header, f"header lacks {key!r}: {header}"
    assert isinstance(header["sequence"], int)
    assert header["observation_stamp_ns"] is None or isinstance(header["observation_stamp_ns"], int)
    assert header["dt"] is None or isinstance(header["dt"], (int, float))
    assert header["horizon"] == 50
    assert isinstance(header["bundle_hash"], str) and header["bundle_hash"]
    assert isinstance(header["timings_ms"], dict)
    return doc


def compare(doc: dict, want: dict) -> None:
    got_model = np.asarray(doc["actions_model"], dtype=np.float64)
    got = np.asarray(doc["actions"], dtype=np.float64)
    want_model = want["actions_model"].numpy().astype(np.float64)
    want_out = want["actions"].astype(np.float64)
    assert got_model.shape == want_model.shape == (50, 32), got_model.shape
    assert got.shape == want_out.shape, f"actions shape {got.shape}, expected {want_out.shape}"
    for label, a, b in (("actions_model", got_model, want_model), ("actions", got, want_out)):
        diff = np.abs(a - b)
        worst = np.unravel_index(int(diff.argmax()), diff.shape)
        assert diff.max() <= ACTION_TOL, f"max |Δ{label}| {diff.max():.3e} at step {worst[0]}, dim {worst[1]}"


@pytest.mark.parametrize("schedule", ["accumulated", "exact"])
def test_actions_match_reference(internvla_bin, reference, tmp_path, schedule):
    out = tmp_path / "chunk.json"
    extra = ["--noise", str(reference.noise_path)]
    if schedule != "accumulated":
        extra += ["--schedule", schedule]
    result = run_act(internvla_bin, reference, out, extra=extra)
    assert result.returncode == 0, f"internvla act failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    compare(read_output(out), reference.results[schedule])


def test_vlm_assets_from_another_folder(internvla_bin, reference, tmp_path):
    bundle = tmp_path / "bundle_without_vlm"
    shutil.copytree(reference.bundle, bundle, ignore=shutil.ignore_patterns("vlm"))
    out = tmp_path / "chunk.json"
    result = run_act(internvla_bin, reference, out, bundle=bundle,
                     extra=["--noise", str(reference.noise_path), "--vlm", str(reference.bundle / "vlm")])
    assert result.returncode == 0, f"internvla act failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    compare(read_output(out), reference.results["accumulated"])


def test_seed_gives_the_same_chunk(internvla_bin, reference, tmp_path):
    chunks = []
    for k, seed in enumerate((11, 11, 12)):
        out = tmp_path / f"seed{k}.json"
        result = run_act(internvla_bin, reference, out, extra=["--seed", str(seed)])
        assert result.returncode == 0, f"internvla act failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
        chunks.append(np.asarray(read_output(out)["actions_model"], dtype=np.float64))
    assert np.array_equal(chunks[0], chunks[1]), "the same --seed must give the same chunk"
    assert not np.array_equal(chunks[0], chunks[2]), "different seeds gave the same chunk"


def test_wrong_state_dimension_is_rejected(internvla_bin, reference, tmp_path):
    out = tmp_path / "bad.json"
    expected = reference.policy.embodiment.state_dim
    result = run_act(internvla_bin, reference, out, state=reference.state_arg(reference.state[:-1]))
    assert result.returncode != 0, "a state with one dim too few must be rejected"
    message = result.stdout + result.stderr
    assert str(expected) in message, f"the error should name the expected dimension {expected}:\n{message}"
    assert not out.exists(), "nothing may be written on bad input"


def test_unknown_camera_is_rejected(internvla_bin, reference, tmp_path):
    out = tmp_path / "bad.json"
    images = {CAMERAS[0]: reference.images[CAMERAS[0]], "rear_bumper": reference.images[CAMERAS[1]]}
    result = run_act(internvla_bin, reference, out, images=images)
    assert result.returncode != 0, "an unknown camera name must be rejected"
    message = result.stdout + result.stderr
    assert "rear_bumper" in message and all(c in message for c in CAMERAS), (
        f"the error should name the unknown camera and list the known ones {CAMERAS}:\n{message}")
    assert not out.exists(), "nothing may be written on bad input"


def main() -> None:
    """Reference side only: export the bundle and print what the CLI will be compared with."""
    with tempfile.TemporaryDirectory() as root:
        ref = Reference(Path(root))
        res = ref.results["accumulated"]
        print(f"bundle: {sorted(p.name for p in ref.bundle.iterdir())}")
        print(f"prompt {ref.pre.input_ids.shape[1]} tokens, grids {ref.pre.image_grid_thw.tolist()}, "
              f"noise floor {ref.noise_floor:.2e}")
        print(f"actions {res['actions'].shape}, max |a| {np.abs(res['actions']).max():.3f}; "
              f"accumulated vs exact {np.abs(res['actions'] - ref.results['exact']['actions']).max():.2e}")


if __name__ == "__main__":
    main()
