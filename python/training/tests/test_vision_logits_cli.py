"""`internvla logits --image` (the Rust CLI) against transformers 5.23.0 on a fresh random Qwen3.5 VLM.

The checkpoint is built here, in a temporary directory, and differs from every committed fixture: its
own seed and shapes (vision depth 3, hidden 48, 3 heads of 16, a 10x10 position table, patch 4; text
hidden 80 with 8 layers [L,L,L,F]x2, tied head). Two odd-sized PNG images (23x17 and 11x41) sit in one
prompt with text around them; each is written in --ids as `<|vision_start|> <|image_pad|> <|vision_end|>`
and the CLI expands the pad to the image's token count, as the Qwen processor does.

Three image paths are checked, each against the transformers processor that it reproduces:
- float: pixels/255 through the torchvision Qwen2VLImageProcessor with do_rescale=False (the official chain);
- pil:   uint8 through Qwen2VLImageProcessorPil;
- pad:   the official resize-with-pad (here to 36x36) first, then the float path.
Compared: the expanded ids, image_grid_thw, get_rope_index positions and delta (exact), prefill and
greedy cached decode logits (<= 1e-4).

The binary is $INTERNVLA_BIN (scripts/test.sh sets it); the tests skip only when it is unset.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy
import torch
from PIL import Image
from transformers import Qwen2VLImageProcessor, Qwen2VLImageProcessorPil, Qwen3_5ForConditionalGeneration

from internvla_training import qwen35_tiny as tiny
from internvla_training.a15.processing import resize_with_pad
from internvla_training.environment import configure_torch
from internvla_training.fixtures import vision as mvf

SEED = 5151
PAD, VIDEO, VSTART, VEND = 250, 251, 248, 249
IMAGE_SIZES = [(23, 17), (11, 41)]  # (H, W): both get resized (24x16 and 16x40)
PROC = dict(patch_size=4, temporal_patch_size=2, merge_size=2, image_mean=[0.5] * 3, image_std=[0.5] * 3,
            size={"shortest_edge": 64, "longest_edge": 4096})
PAD_SIDE = 36
DECODE_STEPS = 4
LOGIT_TOL = 1e-4
GREEDY_MARGIN_MIN = 1e-3
# HF f32 vs float64 on the same inputs: the reference must stay 2x below LOGIT_TOL. (3e-5 held on the
# Intel (AVX-512) VMs; on an AMD EPYC (AVX2) VM torch's f32 GEMMs sum in another order and the pad
# mode's floor measured 3.87e-5, which says nothing about the model's conditioning.)
NOISE_FLOOR_MAX = 5e-5
# A large tied embedding and a small final-norm multiplier keep logits O(1): with unit embeddings and
# the default final norm, logits reach ~80 and HF's own f32 result is 1.2e-4 off its float64 one
# (measured), so no f32 implementation could be held to 1e-4.
EMBED_STD = 3.0
FINAL_NORM_MULTIPLIER = (0.0, 0.056)
CLI_TIMEOUT_S = 600


def build_model():
    cfg = mvf.tiny_vlm_config(
        vision_overrides=dict(depth=3, hidden_size=48, intermediate_size=96, num_heads=3, num_position_embeddings=100),
        text_overrides=dict(hidden_size=80, intermediate_size=160, num_hidden_layers=8,
                            layer_types=(["linear_attention"] * 3 + ["full_attention"]) * 2, head_dim=24,
                            tie_word_embeddings=True,
                            rope_parameters=dict(rope_type="default", rope_theta=1e6, partial_rotary_factor=0.5,
                                                 mrope_section=[2, 2, 2], mrope_interleaved=True)),
    )
    cfg.tie_word_embeddings = True
    torch.manual_seed(SEED)
    model = Qwen3_5ForConditionalGeneration(cfg).eval()
    tiny.randomize_parameters(model, seed=SEED, embed_std=EMBED_STD, final_norm_multiplier=FINAL_NORM_MULTIPLIER)
    return model


def images_u8() -> list[np.ndarray]:
    return [mvf.u8_image(SEED + k, h, w) for k, (h, w) in enumerate(IMAGE_SIZES)]


def hf_pixels(mode: str, imgs: list[np.ndarray]):
    if mode == "pil":
        out = Qwen2VLImageProcessorPil(**PROC)(images=imgs, input_data_format="channels_last", return_tensors="pt")
    else:
        floats = [torch.from_numpy(i).permute(2, 0, 1).float() / 255 for i in imgs]
        if mode == "pad":
            floats = [resize_with_pad(f, PAD_SIDE, PAD_SIDE) for f in floats]
        out = Qwen2VLImageProcessor(**PROC)(images=floats, do_rescale=False, input_data_format="channels_first",
                                            return_tensors="pt")
    return out["pixel_values"], out["image_grid_thw"]


def prompt_blocks() -> list[list[int]]:
    g = torch.Generator().manual_seed(SEED + 7)
    return [torch.randint(0, VSTART, (n,), generator=g).tolist() for n in (4, 9, 70)]


def placeholder_ids() -> list[int]:
    """texts[0] <vs><pad><ve> texts[1] <vs><pad><ve> texts[2]: one pad per image, as the chat template writes it."""
    return mvf.image_prompt([1, 1], prompt_blocks())


@torch.no_grad()
def hf_reference(model, mode: str, imgs):
    pixel_values, grid = hf_pixels(mode, imgs)
    tokens = [int(t * h * w) // 4 for t, h, w in grid.tolist()]
    ids = torch.tensor(mvf.image_prompt(tokens, prompt_blocks()), dtype=torch.int64)
    mm = (ids == PAD).to(torch.int32)[None]
    positions, delta = model.model.get_rope_index(ids[None], mm, image_grid_thw=grid)
    model.model.rope_deltas = None
    out = model(input_ids=ids[None], pixel_values=pixel_values, image_grid_thw=grid, mm_token_type_ids=mm, use_cache=True)
    cache, row = out.past_key_values, out.logits[0, -1]
    rows, fed, margins = [out.logits[0]], [], []
    for _ in range(DECODE_STEPS):
        margins.append(tiny.min_top2_margin(row[None]))
        token = int(torch.argmax(row))
        step = model(input_ids=torch.tensor([[token]]), past_key_values=cache, use_cache=True)
        row = step.logits[0, -1]
        fed.append(token)
        rows.append(step.logits[0])
    model.model.rope_deltas = None
    m64 = model.to(torch.float64)
    try:
        l64 = m64(input_ids=ids[None], pixel_values=pixel_values.double(), image_grid_thw=grid, mm_token_type_ids=mm).logits[0]
    finally:
        model.to(torch.float32)
        model.model.rope_deltas = None
    noise = float((out.logits[0].double() - l64).abs().max())
    return {
        "noise_floor": noise,
        "ids": np.concatenate([ids.numpy(), np.array(fed, dtype=np.int64)]),
        "logits": torch.cat(rows).numpy(),
        "positions": positions[:, 0].numpy(),
        "delta": int(delta.reshape(-1)[0]),
        "grid": grid.numpy(),
        "margin": min(margins),
    }


class Reference:
    def __init__(self, root: Path):
        configure_torch()
        self.model = build_model()
        self.dir = root / "vlm"
        self.model.save_pretrained(self.dir)
        Qwen2VLImageProcessor(**PROC).save_pretrained(self.dir)
        self.images = []
        for k, img in enumerate(images_u8()):
            path = root / f"image{k}.png"
            Image.fromarray(img).save(path)
            assert np.array_equal(np.array(Image.open(path).convert("RGB")), img)
            self.images.append(path)
        self.cache: dict[str, dict] = {}

    def expected(self, mode: str) -> dict:
        if mode not in self.cache:
            self.cache[mode] = hf_reference(self.model, mode, images_u8())
        return self.cache[mode]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Reference:
    return Reference(tmp_path_factory.mktemp("vision_cli"))


def run_cli(binary: str, ref: Reference, out: Path, extra: list[str], images=None) -> subprocess.CompletedProcess:
    ids = ",".join(str(i) for i in placeholder_ids())
    cmd = [binary, "logits", "--model", str(ref.dir), "--ids", ids, "--decode", str(DECODE_STEPS), "--out", str(out)]
    for path in ref.images if images is None else images:
        cmd += ["--image", str(path)]
    return subprocess.run(cmd + extra, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)


MODES = {"float": [], "pil": ["--image-resize", "pil"], "pad": ["--pad-to", str(PAD_SIDE)]}


@pytest.mark.parametrize("mode", list(MODES))
def test_two_images_match_transformers(reference, internvla_bin, tmp_path, mode):
    want = reference.expected(mode)
    assert want["margin"] > GREEDY_MARGIN_MIN, f"greedy margin {want['margin']} too small for a stable comparison"
    assert want["noise_floor"] < NOISE_FLOOR_MAX, f"HF f32 vs f64 differ by {want['noise_floor']:.2e}: ill-conditioned model"
    out = tmp_path / "out.safetensors"
    proc = run_cli(internvla_bin, reference, out, MODES[mode])
    assert proc.returncode == 0, proc.stderr
    got = safetensors.numpy.load_file(str(out))
    np.testing.assert_array_equal(got["image_grid_thw"], want["grid"])
    np.testing.assert_array_equal(got["ids"], want["ids"])
    np.testing.assert_array_equal(got["rope_positions"], want["positions"])
    assert int(got["rope_delta"][0]) == want["delta"]
    diff = float(np.abs(got["logits"] - want["logits"]).max())
    print(f"{mode}: {len(want['ids'])} rows, max |dlogit| = {diff:.2e} (HF f32 vs f64: {want['noise_floor']:.2e})")
    assert diff <= LOGIT_TOL, f"{mode}: max |dlogit| = {diff:.3e}"


def test_image_count_mismatch_is_refused(reference, internvla_bin, tmp_path):
    out = tmp_path / "out.safetensors"
    proc = run_cli(internvla_bin, reference, out, [], images=reference.images[:1])
    assert proc.returncode != 0 and "image block" in proc.stderr, proc.stderr
    assert "panicked" not in proc.stderr and not out.exists()


def test_corrupt_image_is_refused(reference, internvla_bin, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 20)
    out = tmp_path / "out.safetensors"
    proc = run_cli(internvla_bin, reference, out, [], images=[bad, reference.images[1]])
    assert proc.returncode != 0 and "bad.png" in proc.stderr and "decode" in proc.stderr, proc.stderr
    assert "panicked" not in proc.stderr and not out.exists()
