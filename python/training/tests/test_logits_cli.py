"""`internvla logits` (the Rust CLI) against transformers 5.23.0 on a fresh random Qwen3.5 checkpoint.

The checkpoint is built here, in a temporary directory, and differs from every committed fixture (its own
seed and shapes: a tied Qwen3_5ForConditionalGeneration with 8 layers [L,L,L,F]x2, GDN Hk 4 / Hv 8,
Dk 12 / Dv 20, GQA 4 over 1 kv head, rope_theta 1e7), so the runtime cannot pass by matching files.

CLI contract:
    internvla logits --model DIR --ids 1,2,3 [--decode N] --out FILE(.safetensors|.npy)
prefills the ids, then runs N greedy steps (step j feeds argmax of the previous logits row).
.safetensors: `logits` F32 [L+N, V] (rows 0..L-1 prefill, row L+j decode step j), `ids` I64 [L+N]
(prompt then the N generated tokens). .npy: the logits array alone, float32, C order.

The binary is $INTERNVLA_BIN (scripts/test.sh sets it); the tests skip only when it is unset.
Run this file directly (`python python/training/tests/test_logits_cli.py`) to exercise the HF side alone.
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy
import torch
from transformers import Qwen3_5Config, Qwen3_5ForConditionalGeneration

from internvla_training import qwen35_tiny as tiny
from internvla_training.environment import check_versions, configure_torch

SEED = 4242
VOCAB = 384
IMAGE_TOKEN, VIDEO_TOKEN, VISION_START, VISION_END = 380, 381, 378, 379
TEXT_ID_HIGH = VISION_START  # prompts use plain text ids only
PROMPT_LENGTHS = {"short": 12, "long": 130}  # long crosses the 64-token GDN chunk boundary twice
DECODE_STEPS = 6
LOGIT_TOL = 1e-4
GREEDY_MARGIN_MIN = 1e-3  # each greedy choice must win by more than 10x the tolerance
MIN_DISTINCT = 4  # distinct ids among the 6 generated, so decoding is not one repeated token
NOISE_FLOOR_MAX = 2e-5  # HF f32 vs float64 recomputation: the reference itself must be this good
EMBED_STD = 3.0  # large tied embedding: keeps f32 rounding from being amplified through 6 GDN layers
FINAL_NORM_MULTIPLIER = (0.0, 0.056)  # 1 + w ~ N(0, 0.056): logits O(1) with that embedding, and no
#                                       token simply predicts itself (see qwen35_tiny.randomize_parameters)
CLI_TIMEOUT_S = 600


def build_model() -> Qwen3_5ForConditionalGeneration:
    """A checkpoint unlike the fixtures: tied VLM, 8 layers, Hv/Hk = 2 with Dk != Dv, head_dim 24, rotary 12."""
    layer_types = ["linear_attention"] * 3 + ["full_attention"]
    text = dict(
        vocab_size=VOCAB, hidden_size=80, intermediate_size=160, num_hidden_layers=8, layer_types=layer_types * 2,
        num_attention_heads=4, num_key_value_heads=1, head_dim=24,
        linear_num_key_heads=4, linear_num_value_heads=8, linear_key_head_dim=12, linear_value_head_dim=20,
        linear_conv_kernel_dim=4, rms_norm_eps=1e-6, tie_word_embeddings=True,
        rope_parameters=dict(rope_type="default", rope_theta=10_000_000.0, partial_rotary_factor=0.5,
                             mrope_section=[2, 2, 2], mrope_interleaved=True),
    )
    vision = dict(
        depth=1, hidden_size=32, intermediate_size=48, num_heads=2, patch_size=4, temporal_patch_size=2,
        spatial_merge_size=2, out_hidden_size=80, num_position_embeddings=16, hidden_act="gelu_pytorch_tanh",
    )
    cfg = Qwen3_5Config(text_config=text, vision_config=vision, image_token_id=IMAGE_TOKEN,
                        video_token_id=VIDEO_TOKEN, vision_start_token_id=VISION_START,
                        vision_end_token_id=VISION_END, tie_word_embeddings=True)
    torch.manual_seed(SEED)
    model = Qwen3_5ForConditionalGeneration(cfg).eval()
    tiny.randomize_parameters(model, SEED, EMBED_STD, FINAL_NORM_MULTIPLIER)
    return model


def hf_greedy(model, ids: torch.Tensor, steps: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """What the CLI must produce, computed with the HF cache: (logits [L+steps, V] f32, ids [L+steps] i64,
    smallest top-1/top-2 gap over the greedy choices, distance of these logits from a float64 recomputation).
    Also checks HF's cached path against its own uncached forward."""
    prefill_logits, cache = tiny.prefill(model, ids)
    step_ids, step_logits = tiny.greedy_decode(model, cache, prefill_logits[-1], steps)
    logits = torch.cat([prefill_logits, step_logits])
    all_ids = torch.cat([ids, step_ids])
    drift = float((tiny.full_logits(model, all_ids) - logits).abs().max())
    assert drift < LOGIT_TOL, f"HF cached vs uncached logits differ by {drift:.2e}"
    noise = float((tiny.f64_logits(model, all_ids) - logits.double()).abs().max())
    margin = tiny.min_top2_margin(logits[len(ids) - 1 : -1])
    return logits.numpy(), all_ids.numpy(), margin, noise


def pick_prompt(model, length: int, salt: int):
    """First seeded prompt whose greedy path is robust and varied: every choice wins by > GREEDY_MARGIN_MIN,
    at least MIN_DISTINCT ids are generated, none a vision special id (a text-only run should not have to
    feed an image placeholder). Its HF logits must be within NOISE_FLOOR_MAX of float64, else a 1e-4
    comparison against a second f32 implementation would not be meaningful."""
    for attempt in range(16):
        ids = tiny.random_ids(SEED * 100 + salt * 16 + attempt, length, TEXT_ID_HIGH)
        logits, all_ids, margin, noise = hf_greedy(model, ids, DECODE_STEPS)
        generated = all_ids[length:]
        varied = len(set(generated.tolist())) >= MIN_DISTINCT
        if margin > GREEDY_MARGIN_MIN and varied and generated.max() < TEXT_ID_HIGH:
            assert noise < NOISE_FLOOR_MAX, f"reference logits are {noise:.2e} from float64: model ill-conditioned"
            return ids.numpy(), logits, all_ids
    raise RuntimeError(f"no robust {length}-token prompt found")


class Reference:
    """The checkpoint directory plus HF's answers for each prompt."""

    def __init__(self, root: Path):
        check_versions()
        configure_torch()
        self.model = build_model()
        self.dir = root / "qwen35_cli_check"
        self.model.save_pretrained(self.dir)
        self.prompts = {
            name: pick_prompt(self.model, length, salt)
            for salt, (name, length) in enumerate(PROMPT_LENGTHS.items())
        }


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Reference:
    return Reference(tmp_path_factory.mktemp("qwen35"))


def run_cli(binary: str, model_dir: Path, ids: str, out: Path, decode: int | None) -> subprocess.CompletedProcess:
    cmd = [binary, "logits", "--model", str(model_dir), "--ids", ids, "--out", str(out)]
    if decode is not None:
        cmd += ["--decode", str(decode)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)


def read_npy(path: Path) -> np.ndarray:
    array = np.load(path)  # a Fortran-order file would load as a non-C-contiguous 2-D array
    assert array.dtype == np.dtype("<f4"), f"npy dtype {array.dtype}, expected little-endian float32"
    assert array.ndim == 2 and array.flags.c_contiguous, "npy must hold a 2-D array in C order"
    return array


def read_output(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    if path.suffix == ".npy":
        return read_npy(path), None
    tensors = safetensors.numpy.load_file(str(path))
    assert {"logits", "ids"} <= set(tensors), f"safetensors output holds {sorted(tensors)}, needs logits and ids"
    assert tensors["logits"].dtype == np.float32, tensors["logits"].dtype
    assert tensors["ids"].dtype == np.int64, tensors["ids"].dtype
    return tensors["logits"], tensors["ids"]


@pytest.mark.parametrize("fmt", ["safetensors", "npy"])
@pytest.mark.parametrize("prompt", list(PROMPT_LENGTHS))
def test_prefill_and_greedy_decode_match_transformers(reference, internvla_bin, tmp_path, prompt, fmt):
    ids, want_logits, want_ids = reference.prompts[prompt]
    out = tmp_path / f"logits.{fmt}"
    result = run_cli(internvla_bin, reference.dir, ",".join(map(str, ids)), out, DECODE_STEPS)
    assert result.returncode == 0, f"internvla failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"

    got_logits, got_ids = read_output(out)
    assert got_logits.shape == want_logits.shape, f"logits shape {got_logits.shape}, expected {want_logits.shape}"
    if got_ids is not None:
        assert got_ids.shape == want_ids.shape, f"ids shape {got_ids.shape}, expected {want_ids.shape}"
        assert np.array_equal(got_ids, want_ids), (
            f"generated ids differ: got {got_ids[len(ids):].tolist()}, expected {want_ids[len(ids):].tolist()}")
    else:  # npy has no ids: the generated tokens are the argmax of the rows that fed them
        assert np.array_equal(got_logits[len(ids) - 1 : -1].argmax(-1), want_ids[len(ids) :])
    diff = np.abs(got_logits.astype(np.float64) - want_logits)
    worst = np.unravel_index(int(diff.argmax()), diff.shape)
    assert diff.max() <= LOGIT_TOL, (
        f"max |Δlogit| {diff.max():.3e} at row {worst[0]} (of {len(ids)} prompt rows), vocab {worst[1]}")


def test_prefill_only_without_decode_flag(reference, internvla_bin, tmp_path):
    ids, want_logits, _ = reference.prompts["short"]
    out = tmp_path / "prefill.npy"
    result = run_cli(internvla_bin, reference.dir, ",".join(map(str, ids)), out, None)
    assert result.returncode == 0, f"internvla failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    got = read_npy(out)
    assert got.shape == (len(ids), VOCAB)
    assert np.abs(got.astype(np.float64) - want_logits[: len(ids)]).max() <= LOGIT_TOL


def test_id_out_of_vocab_is_rejected(reference, internvla_bin, tmp_path):
    out = tmp_path / "bad.safetensors"
    result = run_cli(internvla_bin, reference.dir, f"1,2,{VOCAB}", out, 2)
    assert result.returncode != 0, "an id equal to the vocab size must be rejected"
    message = result.stdout + result.stderr
    assert str(VOCAB) in message, f"error should mention the vocab size {VOCAB}:\n{message}"
    assert not out.exists(), "nothing may be written on bad input"


def test_empty_ids_are_rejected(reference, internvla_bin, tmp_path):
    out = tmp_path / "empty.npy"
    result = run_cli(internvla_bin, reference.dir, "", out, None)
    assert result.returncode != 0, "an empty --ids must be rejected"
    assert not out.exists(), "nothing may be written on bad input"


def main() -> None:
    """HF side only: build the checkpoint and print what the CLI will be compared with."""
    with tempfile.TemporaryDirectory() as root:
        ref = Reference(Path(root))
        print(f"checkpoint: {sorted(p.name for p in ref.dir.iterdir())}")
        for name, (ids, logits, all_ids) in ref.prompts.items():
            print(f"{name}: {len(ids)} ids, logits {logits.shape}, max |logit| {np.abs(logits).max():.3f}, "
                  f"generated {all_ids[len(ids):].tolist()}")


if __name__ == "__main__":
    main()
