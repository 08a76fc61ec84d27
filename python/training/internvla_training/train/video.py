"""The video branch of stage 2 (spec/official_model.md §7) and its own stage 0.

A frozen video generator scores the foresight tokens: the expert's outputs at the 50 foresight
positions go through `learnable_to_wan_proj` and are fed as the cross-attention `context` of a Wan
transformer (diffusers' `WanTransformer3DModel`), skipping its `text_embedding` as the official code
does. The target is the primary camera at chunk offsets `VIDEO_OFFSETS`, encoded by the Wan VAE
(`AutoencoderKLWan`); latent frame 0 is the clean conditioning frame (timestep 0, excluded from the
loss), the later latent frames are noised with the flow-matching schedule (shift 5, 1000 steps):
noisy = (1 − σ)·clean + σ·ε, target ε − clean.

Deviation, on purpose: the official `get_learnable_token_output` takes suffix positions [1:51]
(it assumes a state token), i.e. foresight tokens 1..49 plus action token 0; here the 50 foresight
tokens [0:50] are used, so the video gradient reaches the foresight path only.

`load_generator(DIR)` reads a diffusers directory (`transformer/`, `vae/`), the layout of
Wan2.2-TI2V-5B-Diffusers; `tiny_generator` builds the CPU-sized one the demo trains in stage 0, where
the context comes from a throw-away embedding of the task tokens (the Wan text encoder's stand-in).
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

VIDEO_OFFSETS = (0, 12, 25, 37, 50)  # T 626-653: image0 at these chunk offsets
SHIFT = 5.0
NUM_TRAIN_TIMESTEPS = 1000

# The config keys (and values) of Wan2.2-TI2V-5B-Diffusers: transformer/config.json, vae/config.json.
WAN22_TI2V_5B_TRANSFORMER = {
    "_class_name": "WanTransformer3DModel", "added_kv_proj_dim": None, "attention_head_dim": 128,
    "cross_attn_norm": True, "eps": 1e-06, "ffn_dim": 14336, "freq_dim": 256, "image_dim": None,
    "in_channels": 48, "num_attention_heads": 24, "num_layers": 30, "out_channels": 48, "patch_size": [1, 2, 2],
    "pos_embed_seq_len": None, "qk_norm": "rms_norm_across_heads", "rope_max_seq_len": 1024, "text_dim": 4096,
}
WAN22_TI2V_5B_VAE = {
    "_class_name": "AutoencoderKLWan", "attn_scales": [], "base_dim": 160, "decoder_base_dim": 256,
    "dim_mult": [1, 2, 4, 4], "dropout": 0.0, "in_channels": 12, "is_residual": True,
    "latents_mean": [0.0] * 48, "latents_std": [1.0] * 48, "num_res_blocks": 2, "out_channels": 12,
    "patch_size": 2, "scale_factor_spatial": 16, "scale_factor_temporal": 4,
    "temperal_downsample": [False, True, True], "z_dim": 48,
}

# The demo's generator: 64² frames → 8×8×(1+1) latents → 4×4×2 = 32 tokens of width 32.
TINY_TRANSFORMER = dict(WAN22_TI2V_5B_TRANSFORMER, attention_head_dim=16, ffn_dim=64, freq_dim=32, in_channels=4,
                        num_attention_heads=2, num_layers=2, out_channels=4, rope_max_seq_len=64, text_dim=32)
TINY_VAE = dict(WAN22_TI2V_5B_VAE, base_dim=8, decoder_base_dim=8, dim_mult=[1, 2, 2, 2], in_channels=3,
                out_channels=3, num_res_blocks=1, patch_size=None, scale_factor_spatial=8, z_dim=4,
                latents_mean=[0.0] * 4, latents_std=[1.0] * 4, is_residual=False)
TINY_FRAME = 64


def _init_kwargs(config: dict) -> dict:
    return {k: v for k, v in config.items() if not k.startswith("_")}


@dataclasses.dataclass
class VideoGenerator:
    """A Wan transformer + VAE pair, frozen once stage 0 is done (`freeze`)."""
    transformer: nn.Module
    vae: nn.Module
    frame_size: int  # frames are resized to frame_size² before the VAE

    @property
    def dim(self) -> int:
        """Width of the cross-attention context (`learnable_to_wan_proj`'s output, 3072 for the 5B)."""
        cfg = self.transformer.config
        return cfg.num_attention_heads * cfg.attention_head_dim

    def freeze(self) -> "VideoGenerator":
        for module in (self.transformer, self.vae):
            module.eval()
            module.requires_grad_(False)
        return self

    def save(self, out_dir: Path) -> None:
        out_dir = Path(out_dir)
        self.transformer.save_pretrained(str(out_dir / "transformer"))
        self.vae.save_pretrained(str(out_dir / "vae"))
        (out_dir / "frame_size.txt").write_text(f"{self.frame_size}\n")

    @torch.no_grad()
    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """frames [B, F, 3, H, W] in [0, 1] → normalised latents [B, C, T, h, w] (VAE mean, official
        `(μ − latents_mean) / latents_std`)."""
        b, f = frames.shape[:2]
        x = F.interpolate(frames.flatten(0, 1).float(), size=(self.frame_size, self.frame_size), mode="bilinear",
                          align_corners=False, antialias=True)
        x = x.unflatten(0, (b, f)).permute(0, 2, 1, 3, 4) * 2.0 - 1.0  # [B, 3, F, H, W] in [-1, 1]
        mu = self.vae.encode(x).latent_dist.mode()
        cfg = self.vae.config
        mean = torch.tensor(cfg.latents_mean, dtype=mu.dtype).view(1, -1, 1, 1, 1)
        std = torch.tensor(cfg.latents_std, dtype=mu.dtype).view(1, -1, 1, 1, 1)
        return (mu - mean) / std


def tiny_generator(seed: int) -> VideoGenerator:
    from diffusers import AutoencoderKLWan, WanTransformer3DModel
    torch.manual_seed(seed)
    return VideoGenerator(WanTransformer3DModel(**_init_kwargs(TINY_TRANSFORMER)),
                          AutoencoderKLWan(**_init_kwargs(TINY_VAE)), TINY_FRAME)


def load_generator(directory: Path, frame_size: int | None = None) -> VideoGenerator:
    """A diffusers Wan directory (`transformer/`, `vae/`; e.g. Wan2.2-TI2V-5B-Diffusers), frozen.
    frame_size: frames are resized to it (224 for the 5B, the official target size); a
    frame_size.txt written by `VideoGenerator.save` gives it otherwise."""
    from diffusers import AutoencoderKLWan, WanTransformer3DModel
    directory = Path(directory)
    for sub in ("transformer", "vae"):
        if not (directory / sub / "config.json").is_file():
            raise FileNotFoundError(f"video generator {directory}: no {sub}/config.json (expected the diffusers "
                                    "layout of Wan2.2-TI2V-5B-Diffusers: transformer/ and vae/)")
    transformer = _from_directory(WanTransformer3DModel, directory / "transformer")
    vae = _from_directory(AutoencoderKLWan, directory / "vae")
    if frame_size is None:
        marker = directory / "frame_size.txt"
        frame_size = int(marker.read_text()) if marker.is_file() else 224
    return VideoGenerator(transformer, vae, frame_size).freeze()


def _from_directory(cls, folder: Path) -> nn.Module:
    """`cls.from_config(config.json)` + its safetensors weights (one file, or the shards an
    `*.safetensors.index.json` lists), strict, upcast to f32. diffusers' own `from_pretrained` needs
    `accelerate` for the Wan classes (their `_keep_in_fp32_modules`), which the pinned stack lacks."""
    import json

    import safetensors.torch
    model = cls.from_config(json.loads((folder / "config.json").read_text()))
    index = sorted(folder.glob("*.safetensors.index.json"))
    if index:
        files = sorted(set(json.loads(index[0].read_text())["weight_map"].values()))
    else:
        files = [p.name for p in sorted(folder.glob("*.safetensors"))]
    if not files:
        raise FileNotFoundError(f"video generator {folder}: no *.safetensors weights")
    state = {}
    for name in files:
        state.update(safetensors.torch.load_file(str(folder / name)))
    missing, unexpected = model.load_state_dict({k: v.float() for k, v in state.items()}, strict=False)
    if missing or unexpected:
        raise ValueError(f"video generator {folder}: weights do not fit the config: missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]}")
    return model.float()


@contextlib.contextmanager
def context_without_text_embedding(transformer):
    """M 1252-1303: the projected foresight tokens are WAN's cross-attention context as they are;
    diffusers' forward always runs `condition_embedder.text_embedder`, so it is bypassed here."""
    embedder = transformer.condition_embedder
    saved = embedder.text_embedder
    embedder.text_embedder = nn.Identity()
    try:
        yield
    finally:
        embedder.text_embedder = saved


def sample_sigma(batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Flow-matching σ of the Wan scheduler: u ~ U(0, 1), σ = shift·u / (1 + (shift − 1)·u)."""
    u = torch.rand(batch, generator=generator)
    return SHIFT * u / (1 + (SHIFT - 1) * u)


def video_flow_loss(gen: VideoGenerator, latents: torch.Tensor, context: torch.Tensor,
                    generator: torch.Generator | None = None) -> torch.Tensor:
    """Teacher-forced flow-matching loss on latent frames 1.. (frame 0 clean, timestep 0, excluded).
    latents [B, C, T, h, w]; context [B, N, dim] (already the cross-attention width)."""
    b, _, t_lat, h, w = latents.shape
    if t_lat < 2:
        raise ValueError(f"video latents have {t_lat} frame(s); the loss needs a future frame")
    sigma = sample_sigma(b, generator).to(latents.dtype)
    noise = torch.randn(latents.shape, generator=generator, dtype=latents.dtype)
    s = sigma.view(b, 1, 1, 1, 1)
    noisy = (1 - s) * latents + s * noise
    noisy[:, :, 0] = latents[:, :, 0]
    p_t, p_h, p_w = gen.transformer.config.patch_size
    per_frame = (h // p_h) * (w // p_w)
    timestep = (sigma * NUM_TRAIN_TIMESTEPS)[:, None].expand(b, (t_lat // p_t) * per_frame).clone()
    timestep[:, :per_frame] = 0.0  # Wan2.2 TI2V: the clean first frame's tokens run at t = 0
    with context_without_text_embedding(gen.transformer):
        pred = gen.transformer(noisy, timestep, context, return_dict=False)[0]
    target = noise - latents
    return F.mse_loss(pred[:, :, 1:].float(), target[:, :, 1:].float())


class TaskContext(nn.Module):
    """Stage 0's context: an embedding of the task's token ids (stand-in for Wan's text encoder),
    thrown away after stage 0. In stage 2 the foresight tokens take its place."""

    def __init__(self, vocab: int, dim: int, length: int):
        super().__init__()
        self.embed = nn.Embedding(vocab, dim)
        self.length = length

    def forward(self, token_ids: list[list[int]]) -> torch.Tensor:
        rows = []
        for ids in token_ids:
            ids = (list(ids) + [0] * self.length)[: self.length]
            rows.append(self.embed(torch.tensor(ids, dtype=torch.int64)))
        return torch.stack(rows)
