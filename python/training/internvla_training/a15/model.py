"""The A1.5 network (spec/official_model.md): configs, modules, seeded re-randomization and the
building blocks of the forward.

- §1.1 / §1.4: the VLM is transformers' `Qwen3_5ForConditionalGeneration`, the action expert a
  `Qwen3_5TextModel` (hidden/intermediate of its own, everything else copied from the VLM text config)
  with `embed_tokens = None`; `PolicyNet.state_dict()` is the checkpoint (names start with `model.`).
- §1.3: the embedding is resized to max(len(tok), action_max + 1, old, old + 2048) rows.
- §4: the time embedding (float64, sin block then cos block) and the two t schedules.
- §3: gated attention over [prefix K/V ; own K/V] under one softmax, and the Gated DeltaNet continued
  from a (conv, recurrent) state; `A15Policy` (policy.py) runs the expert as a loop over these.
- §10.1: rotary `inv_freq` (VLM text, expert, vision tower) bf16-rounded when the policy config says
  `dtype: "bfloat16"` (the official construction casts the non-persistent buffers), exact otherwise.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Qwen3_5Config, Qwen3_5ForConditionalGeneration, Qwen3_5TextConfig, Qwen3_5TextModel
from transformers.models.qwen3_5 import modeling_qwen3_5 as qwen35

from internvla_ref.prompt import NUM_ACTION_TOKENS

from .. import qwen35_tiny

FULL, LINEAR = "full_attention", "linear_attention"


# ------------------------------------------------------------------------------------------- configs

def expert_config(text_cfg, hidden_size: int, intermediate_size: int) -> Qwen3_5TextConfig:
    """§1.4: `Qwen3_5TextConfig()` defaults with hidden/intermediate of the expert and head dims, head
    counts, depth, positions, RoPE, eps, layer types and all `linear_*` copied from the VLM."""
    copied = {name: copy.deepcopy(getattr(text_cfg, name)) for name in (
        "head_dim", "num_attention_heads", "num_key_value_heads", "num_hidden_layers", "max_position_embeddings",
        "rope_parameters", "rms_norm_eps", "layer_types", "linear_conv_kernel_dim", "linear_key_head_dim",
        "linear_value_head_dim", "linear_num_key_heads", "linear_num_value_heads")}
    # vocab_size is irrelevant (embed_tokens is removed); 1 keeps the throw-away table small.
    return Qwen3_5TextConfig(hidden_size=hidden_size, intermediate_size=intermediate_size, vocab_size=1,
                             attn_implementation="eager", **copied)


def resized_vocab(tokenizer_len_with_actions: int, action_max: int, old_rows: int) -> int:
    """`ensure_qwen35_action_tokens` (§1.3): max(len(tok), action_max + 1, old, old + 2048)."""
    return max(tokenizer_len_with_actions, action_max + 1, old_rows, old_rows + NUM_ACTION_TOKENS)


# ------------------------------------------------------------------------------------------- modules

class Qwen35WithExpert(nn.Module):
    """`model.qwen3_5_with_expert`: the VLM (`qwen3_5`) and the action expert (`action_expert`)."""

    def __init__(self, vlm_cfg: Qwen3_5Config, exp_cfg: Qwen3_5TextConfig):
        super().__init__()
        self.qwen3_5 = Qwen3_5ForConditionalGeneration(vlm_cfg)
        self.action_expert = Qwen3_5TextModel(exp_cfg)
        self.action_expert.embed_tokens = None


class A15Model(nn.Module):
    """`model.*` of the policy: the two stacks and the flow-matching heads (M 558-594, all Linear with bias)."""

    def __init__(self, vlm_cfg: Qwen3_5Config, exp_cfg: Qwen3_5TextConfig, policy_cfg: dict, wan_dim: int):
        super().__init__()
        width = exp_cfg.hidden_size
        action_dim = policy_cfg["max_action_dim"]
        self.qwen3_5_with_expert = Qwen35WithExpert(vlm_cfg, exp_cfg)
        self.action_in_proj = nn.Linear(action_dim, width)
        self.action_out_proj = nn.Linear(width, action_dim)
        self.action_time_mlp_in = nn.Linear(2 * width, width)
        self.action_time_mlp_out = nn.Linear(width, width)
        self.learnable_tokens = nn.Parameter(torch.zeros(policy_cfg["num_learnable_tokens"], width))
        self.learnable_tokens_in_proj = nn.Linear(width, width)
        # Training-only WAN bridge (§7); in the checkpoint, ignored at inference.
        self.learnable_to_wan_proj = nn.Linear(width, wan_dim)
        self.register_buffer("_wan_grid_sizes", torch.tensor([2, 7, 7], dtype=torch.int64))


class PolicyNet(nn.Module):
    """The policy module whose `state_dict` is the checkpoint (names start with `model.`)."""

    def __init__(self, vlm_cfg: Qwen3_5Config, exp_cfg: Qwen3_5TextConfig, policy_cfg: dict, wan_dim: int):
        super().__init__()
        self.model = A15Model(vlm_cfg, exp_cfg, policy_cfg, wan_dim)

    @property
    def vlm(self) -> Qwen3_5ForConditionalGeneration:
        return self.model.qwen3_5_with_expert.qwen3_5

    @property
    def expert(self) -> Qwen3_5TextModel:
        return self.model.qwen3_5_with_expert.action_expert


def rotary_modules(net: PolicyNet) -> list[nn.Module]:
    return [m for m in net.model.qwen3_5_with_expert.modules()
            if isinstance(m, (qwen35.Qwen3_5TextRotaryEmbedding, qwen35.Qwen3_5VisionRotaryEmbedding))]


@torch.no_grad()
def set_rotary(net: PolicyNet, mode: str) -> None:
    """§10.1. "bf16": inv_freq rounded to bf16 and upcast, as `module.to(bfloat16)` at construction
    followed by `.to(float32)` leaves them; "exact": the f32 values transformers computes."""
    assert mode in ("bf16", "exact"), mode
    for module in rotary_modules(net):
        cfg = module.config
        fn = (module.compute_axial_rope_parameters if isinstance(module, qwen35.Qwen3_5VisionRotaryEmbedding)
              else module.compute_default_rope_parameters)
        exact, _ = fn(cfg)
        value = exact.to(torch.bfloat16).to(torch.float32) if mode == "bf16" else exact
        module.inv_freq.copy_(value.to(module.inv_freq.dtype))
        module.original_inv_freq.copy_(value.to(module.original_inv_freq.dtype))


def build_net(policy_cfg: dict, vlm_cfg_dict: dict, embed_rows: int, wan_dim: int) -> PolicyNet:
    """The policy network of a VLM config.json (pre-resize vocab) with `embed_rows` embedding rows, eager
    attention everywhere; weights as the constructors draw them."""
    cfg = Qwen3_5Config.from_dict(copy.deepcopy(vlm_cfg_dict))
    cfg._attn_implementation = "eager"
    cfg.text_config._attn_implementation = "eager"
    cfg.vision_config._attn_implementation = "eager"
    exp_cfg = expert_config(cfg.text_config, policy_cfg["action_expert_hidden_size"],
                            policy_cfg["action_expert_intermediate_size"])
    net = PolicyNet(cfg, exp_cfg, policy_cfg, wan_dim)
    if embed_rows != cfg.text_config.vocab_size:
        net.vlm.resize_token_embeddings(embed_rows, mean_resizing=False)
    return net.eval()


# ------------------------------------------------------------------------------------ randomization

@dataclasses.dataclass
class InitScales:
    """Seeded re-randomization. Default init would leave norms at 0/1 and hide (1+w) bugs. The
    residual streams are kept large next to the mixer outputs (big embeddings, big foresight tokens),
    which keeps f32 rounding from being amplified by the GDN gated norms (see qwen35_tiny)."""
    embed_std: float = 2.0
    vlm_final_norm: tuple[float, float] = (1.0, 0.1)
    learnable_tokens_std: float = 2.0
    head_weight_gain: float = 1.0  # head Linear weights ~ N(0, gain / sqrt(fan_in))
    head_bias_std: float = 0.1
    time_mlp_out_gain: float = 3.0
    action_out_gain: float = 1.0
    vision_out_gain: float = 3.0  # merger.linear_fc2 scaled: image tokens about as large as text embeddings


class _Wrap(nn.Module):  # qwen35_tiny.text_model() reads `.model`
    def __init__(self, inner):
        super().__init__()
        self.model = inner


@torch.no_grad()
def randomize(net: PolicyNet, seed: int, scales: InitScales) -> None:
    qwen35_tiny.randomize_parameters(net.vlm, seed, scales.embed_std, scales.vlm_final_norm)
    merger_out = net.vlm.model.visual.merger.linear_fc2
    merger_out.weight.mul_(scales.vision_out_gain)
    merger_out.bias.mul_(scales.vision_out_gain)
    qwen35_tiny.randomize_parameters(_Wrap(net.expert), seed + 1, embed_std=0.0)
    gen = torch.Generator().manual_seed(seed + 2)
    m = net.model
    for name, lin in [("action_in_proj", m.action_in_proj), ("action_out_proj", m.action_out_proj),
                      ("action_time_mlp_in", m.action_time_mlp_in), ("action_time_mlp_out", m.action_time_mlp_out),
                      ("learnable_tokens_in_proj", m.learnable_tokens_in_proj),
                      ("learnable_to_wan_proj", m.learnable_to_wan_proj)]:
        gain = {"action_time_mlp_out": scales.time_mlp_out_gain,
                "action_out_proj": scales.action_out_gain}.get(name, scales.head_weight_gain)
        fan_in = lin.weight.shape[1]
        lin.weight.copy_(torch.randn(lin.weight.shape, generator=gen) * gain / math.sqrt(fan_in))
        lin.bias.copy_(torch.randn(lin.bias.shape, generator=gen) * scales.head_bias_std)
    m.learnable_tokens.copy_(torch.randn(m.learnable_tokens.shape, generator=gen) * scales.learnable_tokens_std)



# ---------------------------------------------------------------------------------- forward pieces

def time_embedding(t: torch.Tensor, width: int, min_period: float, max_period: float) -> torch.Tensor:
    """M 74-90 (pi0's create_sinusoidal_pos_embedding), in float64: frac = linspace(0, 1, width/2),
    period = min·(max/min)^frac, arg = (1/period·2π)·t, [sin(arg) ‖ cos(arg)]. t is [B]."""
    if width % 2:
        raise ValueError(f"time embedding width {width} must be even")
    fraction = torch.linspace(0.0, 1.0, width // 2, dtype=torch.float64)
    period = min_period * (max_period / min_period) ** fraction
    scaling = 1.0 / period * 2 * math.pi
    arg = scaling[None, :] * t.to(torch.float64)[:, None]
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=1)


def schedule_times(schedule: str, steps: int) -> tuple[list[torch.Tensor], torch.Tensor]:
    """The t fed at each step and dt, as f32 scalars.
    accumulated: t = 1 (f32 tensor), `while t >= -dt/2: …; t = t + dt` (standard backend, M 807-833).
    exact: t_k = f32(1 + k·dt) with k·dt in float64 (equals the optimized backend's Python-float t)."""
    dt = torch.tensor(-1.0 / steps, dtype=torch.float32)
    times = []
    if schedule == "accumulated":
        t = torch.tensor(1.0, dtype=torch.float32)
        while t >= -dt / 2:
            times.append(t.clone())
            t = t + dt
    elif schedule == "exact":
        py_t = 1.0
        for k in range(steps):
            value = torch.tensor(1.0 + k * (-1.0 / steps), dtype=torch.float32)
            assert value == torch.tensor(py_t, dtype=torch.float32), (k, py_t)
            times.append(value)
            py_t += -1.0 / steps
    else:
        raise ValueError(f"schedule {schedule!r}: expected accumulated or exact")
    assert len(times) == steps, len(times)
    return times, dt


def gated_attention(attn: qwen35.Qwen3_5Attention, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor,
                    kv_before: list[tuple[torch.Tensor, torch.Tensor]], mask: torch.Tensor | None):
    """Q 740-793 with keys [kv_before… ; own] under one softmax (eager math: (qKᵀ)·scale + mask,
    softmax in f32, or f64 in the float64 reference). Returns (o_proj output, own (K, V) after
    k_norm and RoPE)."""
    batch, length, _ = x.shape
    head_dim = attn.head_dim
    query, gate = torch.chunk(attn.q_proj(x).view(batch, length, -1, 2 * head_dim), 2, dim=-1)
    gate = gate.reshape(batch, length, -1)
    query = attn.q_norm(query.reshape(batch, length, -1, head_dim)).transpose(1, 2)
    key = attn.k_norm(attn.k_proj(x).view(batch, length, -1, head_dim)).transpose(1, 2)
    value = attn.v_proj(x).view(batch, length, -1, head_dim).transpose(1, 2)
    query, key = qwen35.apply_rotary_pos_emb(query, key, cos, sin)
    keys = torch.cat([k for k, _ in kv_before] + [key], dim=2)
    values = torch.cat([v for _, v in kv_before] + [value], dim=2)
    keys = qwen35.repeat_kv(keys, attn.num_key_value_groups)
    values = qwen35.repeat_kv(values, attn.num_key_value_groups)
    scores = torch.matmul(query, keys.transpose(2, 3)) * attn.scaling
    if mask is not None:
        scores = scores + mask
    softmax_dtype = torch.float64 if query.dtype == torch.float64 else torch.float32
    weights = F.softmax(scores, dim=-1, dtype=softmax_dtype).to(query.dtype)
    out = torch.matmul(weights, values).transpose(1, 2).reshape(batch, length, -1)
    out = out * torch.sigmoid(gate)
    return attn.o_proj(out), (key, value)


def gdn_with_state(gdn: qwen35.Qwen3_5GatedDeltaNet, x: torch.Tensor, conv_prev: torch.Tensor | None,
                   recurrent: torch.Tensor | None):
    """Q 445-626 continued from a state: conv over [last K-1 pre-conv inputs ; new], delta rule from
    `recurrent`. Returns (output, (conv_prev', recurrent')). With (None, None) this is exactly the
    module's own forward without a cache (zero state)."""
    batch, length, _ = x.shape
    mixed = gdn.in_proj_qkv(x).transpose(1, 2)
    full = mixed if conv_prev is None else torch.cat([conv_prev, mixed], dim=-1)
    conv = qwen35.causal_conv1d_fn(full, gdn.conv1d.weight.squeeze(1), gdn.conv1d.bias,
                                   activation=gdn.activation)[:, :, -length:]
    keep = gdn.conv_kernel_size - 1
    if full.shape[-1] < keep:
        full = F.pad(full, (keep - full.shape[-1], 0))
    conv_next = full[:, :, -keep:].clone()
    conv = conv.transpose(1, 2)
    z = gdn.in_proj_z(x).reshape(batch, length, -1, gdn.head_v_dim)
    b, a = gdn.in_proj_b(x), gdn.in_proj_a(x)
    query, key, value = torch.split(conv, [gdn.key_dim, gdn.key_dim, gdn.value_dim], dim=-1)
    query = query.reshape(batch, length, -1, gdn.head_k_dim)
    key = key.reshape(batch, length, -1, gdn.head_k_dim)
    value = value.reshape(batch, length, -1, gdn.head_v_dim)
    beta = b.sigmoid()
    # HF: -A_log.float().exp() * softplus(a.float() + dt_bias); the casts are no-ops in f32 and are
    # dropped so the float64 reference has no f32 step here.
    g = -gdn.A_log.to(a.dtype).exp() * F.softplus(a + gdn.dt_bias)
    out, state = qwen35.torch_chunk_gated_delta_rule(query, key, value, g=g, beta=beta, initial_state=recurrent,
                                                      output_final_state=True, use_qk_l2norm_in_kernel=True)
    out = gdn.norm(out.reshape(-1, gdn.head_v_dim), z.reshape(-1, gdn.head_v_dim)).reshape(batch, length, -1)
    return gdn.out_proj(out), (conv_next, state)
