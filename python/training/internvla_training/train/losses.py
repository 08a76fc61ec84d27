"""The training losses of spec/official_model.md §4 and §7, on the eval-time code paths of
`A15Policy` (the prefix K/V come out of `prefix_from_cache`, the suffix goes through
`suffix_forward`: same foresight tokens, time MLP, block-causal mask, positions and expert loop as
at inference).

- CE: next-token cross-entropy over the label tokens (FAST ids, subtask text, VQA answers).
- Flow matching (M 1119-1126): t ~ Beta(1.5, 1)·0.999 + 0.001, x_t = t·ε + (1 − t)·a, target
  u = ε − a, MSE over the 50×32 action slots of robot rows. The expert sees the prefix columns before
  the first FAST token only, its positions anchored at the token before it (§3.3, §3.4).
- Video (§7): the expert's outputs at the 50 foresight positions → `learnable_to_wan_proj` → the
  frozen Wan's cross-attention context (`video.video_flow_loss`).
Total (stage 2) = CE + α·video + β·flow with α = 1, β = 10; stage 1 is CE alone.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from transformers.cache_utils import DynamicCache

from .samples import IGNORE, Batch
from .video import VideoGenerator, video_flow_loss


@dataclasses.dataclass
class LossWeights:
    ce: float = 1.0
    video: float = 1.0  # α
    flow: float = 10.0  # β
    # The flow MSE over the embodiment's action slots only (lerobot pi0's `original_action_dim`
    # cut) instead of all 32: on a 2-joint arm the 30 zero-padded slots are trivial (u = x_t / t)
    # and would dilute the real joints' share of the gradient 16×. False: the official mean.
    flow_real_dims_only: bool = False
    # (t, ε) draws per robot row: the flow MSE averaged over this many noisy copies of each chunk,
    # all sharing the row's prefix (one VLM pass). The same objective with a lower-variance
    # estimate, for the price of the small expert only; 1 is the official single draw.
    flow_samples: int = 1


def sample_time(batch: int, cfg: dict, generator: torch.Generator | None = None) -> torch.Tensor:
    """t ~ Beta(α, β)·scale + offset with the config's time_sampling_* (1.5, 1, 0.999, 0.001)."""
    beta = torch.distributions.Beta(torch.tensor(cfg["time_sampling_beta_alpha"], dtype=torch.float32),
                                    torch.tensor(cfg["time_sampling_beta_beta"], dtype=torch.float32))
    if generator is None:
        u = beta.sample((batch,))
    else:  # Beta via two Gammas is not generator-aware: draw it from uniforms by inversion (β = 1 here)
        if cfg["time_sampling_beta_beta"] != 1.0:
            raise ValueError("seeded time sampling supports Beta(α, 1) only")
        u = torch.rand(batch, generator=generator) ** (1.0 / cfg["time_sampling_beta_alpha"])
    return u * cfg["time_sampling_scale"] + cfg["time_sampling_offset"]


def prefix_forward(policy, batch: Batch):
    """The VLM over the whole training sequence (causal, mRoPE), with gradients: (logits of the
    next tokens [B, P, V], the expert's `Prefix`)."""
    vlm = policy.net.vlm
    cache = DynamicCache(config=vlm.config.text_config)
    out = vlm.model(input_ids=batch.input_ids, attention_mask=batch.attention_mask,
                    pixel_values=batch.pixel_values, image_grid_thw=batch.image_grid_thw,
                    mm_token_type_ids=batch.mm_token_type_ids, position_ids=batch.positions,
                    past_key_values=cache, use_cache=True)
    logits = vlm.lm_head(out.last_hidden_state)
    # §3.4 training rule: the anchor is the position of the token just before the first FAST token
    # (or before the end of the expert's prefix when the subtask is hidden from it: `Batch.expert_end`)
    anchor_index = (batch.expert_end - 1).clamp(min=0)
    anchor = torch.gather(batch.positions, 2, anchor_index.view(1, -1, 1).expand(3, -1, 1))[..., 0]
    prefix = policy.prefix_from_cache(cache, anchor, batch.input_ids.shape[1], None)
    return logits, prefix


def ce_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Next-token CE over the label tokens only (labels shifted by one)."""
    shift_logits = logits[:, :-1].float()
    shift_labels = labels[:, 1:]
    if not bool((shift_labels != IGNORE).any()):
        return shift_logits.sum() * 0.0
    return F.cross_entropy(shift_logits.reshape(-1, shift_logits.shape[-1]), shift_labels.reshape(-1),
                           ignore_index=IGNORE)


def compute_losses(policy, batch: Batch, stage: int, video_gen: VideoGenerator | None = None,
                   video_latents: torch.Tensor | None = None, weights: LossWeights = LossWeights(),
                   generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """{"ce", "flow", "video", "total"} for one batch; stage 1 computes CE only."""
    logits, prefix = prefix_forward(policy, batch)
    losses = {"ce": ce_loss(logits, batch.labels)}
    total = weights.ce * losses["ce"]
    robot = batch.robot
    if stage >= 2 and bool(robot.any()):
        robot_rows = torch.nonzero(robot)[:, 0]
        if weights.flow_samples < 1:
            raise ValueError(f"flow_samples {weights.flow_samples}: must be at least 1")
        rows = robot_rows.repeat(weights.flow_samples)  # copy k of row r at k·R + r
        sub = _select_prefix(prefix, rows)
        a = batch.actions[rows]
        t = sample_time(len(rows), policy.config, generator)
        noise = torch.randn(a.shape, generator=generator, dtype=a.dtype)
        x_t = t.view(-1, 1, 1) * noise + (1 - t.view(-1, 1, 1)) * a
        cols = torch.arange(batch.input_ids.shape[1])[None, :]
        start = batch.expert_end[rows][:, None]
        blocked = (cols >= start) | (batch.attention_mask[rows] == 0)  # FAST span (or the whole turn) to the end, and padding
        velocity, expert_out = policy.suffix_forward(sub, x_t, t, prefix_blocked=blocked)
        # The foresight outputs do not see the action tokens (block-causal mask): the first copy's serve
        # the video loss for every draw.
        expert_out = expert_out[: len(robot_rows)]
        rows = robot_rows
        if weights.flow_real_dims_only:
            slots = torch.tensor(sorted(policy.embodiment.action_reorder))
            losses["flow"] = F.mse_loss(velocity[..., slots], (noise - a)[..., slots])
        else:
            losses["flow"] = F.mse_loss(velocity, noise - a)
        total = total + weights.flow * losses["flow"]
        if video_gen is not None and video_latents is not None:
            n_fs = policy.config["num_learnable_tokens"]
            keep = batch.video_rows[rows]
            if bool(keep.any()):
                context = policy.net.model.learnable_to_wan_proj(expert_out[keep, :n_fs])
                losses["video"] = video_flow_loss(video_gen, video_latents, context, generator)
                total = total + weights.video * losses["video"]
    losses["total"] = total
    return losses


def _select_prefix(prefix, rows: torch.Tensor):
    return dataclasses.replace(prefix, kv={i: (k[rows], v[rows]) for i, (k, v) in prefix.kv.items()},
                               max_position=prefix.max_position[:, rows], gdn_cache={})
