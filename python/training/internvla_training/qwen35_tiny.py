"""Tiny random Qwen3.5 checkpoints and the HF reference computations the Rust runtime is checked against.

Shared by the fixture generators (`fixtures.qwen35`, `fixtures.vision`, the A1.5 policy's
`a15.randomize`) and the CLI tests (a fresh checkpoint per test run): seeded re-randomization, forwards
with named taps, cached prefill and greedy decode, cache snapshots, and the float64 reference (the f64
gated delta rule and RMSNorms, also patched in by `a15.float64`). Everything runs on CPU in float32 with
the pure-PyTorch fallbacks of transformers 5.23.0 (no fla / causal-conv1d kernels), see spec/qwen35.md §9.
"""

from __future__ import annotations

import contextlib
import copy

import torch
from torch import nn
from transformers.cache_utils import DynamicLayer, LinearAttentionLayer
from transformers.models.qwen3_5 import modeling_qwen3_5 as qwen35

# Re-randomization scales (spec/qwen35.md §9.2). Default init leaves norms at 0 / 1, which would hide
# a missing "+1" on zero-centered RMSNorms; every parameter is redrawn instead.
LINEAR_STD = 0.08
ZERO_CENTERED_NORM_STD = 0.1
GATED_NORM_STD = 0.1  # weight = 1 + N(0, std)
LAYER_NORM_STD = 0.1  # weight = 1 + N(0, std), bias = N(0, std)
CONV1D_STD = 0.3  # depthwise GDN conv taps; larger than linears so the SiLU after the conv is not ~linear
DT_BIAS_STD = 0.5  # dt_bias = 1 + N(0, std)
A_RANGE = (0.01, 16.0)  # A_log = log U(lo, hi)


def randomize_parameters(
    model: nn.Module, seed: int, embed_std: float, final_norm_multiplier: tuple[float, float] = (1.0, 0.1)
) -> dict[str, str]:
    """Redraws every parameter of a Qwen3.5 model from a seeded generator.

    `final_norm_multiplier` (mean, std): the final zero-centered norm multiplies by 1 + w ~ N(mean, std),
    i.e. its stored weight is N(mean - 1, std); the default equals the other zero-centered norms. Tied
    models pass mean 0: a large tied embedding (which keeps the residual stream large next to the mixer
    outputs, so f32 rounding is not amplified through the Gated-DeltaNet layers) would otherwise make
    every token predict itself, and greedy decoding would repeat one token.

    Returns {parameter name: rule} so callers can record what was drawn. Tied weights are drawn once
    (the first module owning them, the embedding, wins). Raises if any parameter is left untouched.
    """
    gen = torch.Generator().manual_seed(seed)

    def normal(shape, std, mean=0.0):
        return torch.randn(shape, generator=gen, dtype=torch.float32) * std + mean

    rules: dict[str, str] = {}
    done: set[int] = set()
    final_norm = text_model(model).norm
    with torch.no_grad():
        for module_name, module in model.named_modules():
            for param_name, param in module.named_parameters(recurse=False):
                if id(param) in done:
                    continue
                full = f"{module_name}.{param_name}" if module_name else param_name
                shape = param.shape
                if isinstance(module, qwen35.Qwen3_5GatedDeltaNet) and param_name == "A_log":
                    uniform = torch.rand(shape, generator=gen, dtype=torch.float32)
                    value, rule = (A_RANGE[0] + (A_RANGE[1] - A_RANGE[0]) * uniform).log(), "log U(0.01,16)"
                elif isinstance(module, qwen35.Qwen3_5GatedDeltaNet) and param_name == "dt_bias":
                    value, rule = normal(shape, DT_BIAS_STD, 1.0), f"1+N(0,{DT_BIAS_STD})"
                elif module is final_norm:
                    mean, std = final_norm_multiplier
                    value, rule = normal(shape, std, mean - 1.0), f"N({mean - 1.0!r},{std!r})"
                elif isinstance(module, qwen35.Qwen3_5RMSNorm):
                    value, rule = normal(shape, ZERO_CENTERED_NORM_STD), f"N(0,{ZERO_CENTERED_NORM_STD})"
                elif isinstance(module, qwen35.Qwen3_5RMSNormGated):
                    value, rule = normal(shape, GATED_NORM_STD, 1.0), f"1+N(0,{GATED_NORM_STD})"
                elif isinstance(module, nn.LayerNorm) and param_name == "weight":
                    value, rule = normal(shape, LAYER_NORM_STD, 1.0), f"1+N(0,{LAYER_NORM_STD})"
                elif isinstance(module, nn.LayerNorm) and param_name == "bias":
                    value, rule = normal(shape, LAYER_NORM_STD), f"N(0,{LAYER_NORM_STD})"
                elif isinstance(module, nn.Embedding) and module_name.endswith("embed_tokens"):
                    value, rule = normal(shape, embed_std), f"N(0,{embed_std})"
                elif isinstance(module, nn.Conv1d):
                    value, rule = normal(shape, CONV1D_STD), f"N(0,{CONV1D_STD})"
                elif isinstance(module, (nn.Linear, nn.Conv3d, nn.Embedding)):
                    # linears (+ vision biases), the vision patch embed and the vision pos-embed table
                    value, rule = normal(shape, LINEAR_STD), f"N(0,{LINEAR_STD})"
                else:
                    raise TypeError(f"no randomization rule for {full} ({type(module).__name__})")
                param.copy_(value)
                done.add(id(param))
                rules[full] = rule
    missing = [name for name, p in model.named_parameters() if id(p) not in done]
    assert not missing, f"parameters not re-randomized: {missing}"
    return rules


def round_parameters_to_bf16(model: nn.Module) -> None:
    """Rounds every f32 parameter to the nearest bf16 value, keeping f32 storage (exact upcast)."""
    with torch.no_grad():
        for param in model.parameters():
            param.copy_(param.to(torch.bfloat16).to(torch.float32))


def text_model(model: nn.Module) -> qwen35.Qwen3_5TextModel:
    """The Qwen3_5TextModel inside a CausalLM (`model.model`) or a VLM (`model.model.language_model`)."""
    inner = model.model
    return inner.language_model if isinstance(inner, qwen35.Qwen3_5Model) else inner


def text_config(model: nn.Module):
    return model.config.get_text_config(decoder=True)


@torch.no_grad()
def forward_with_taps(model: nn.Module, ids: torch.Tensor) -> dict[str, torch.Tensor]:
    """One uncached forward over ids (1-D). Returns named taps without batch dim:
    embed, layer.{i}.mixer (token mixer output before the residual add), layer.{i}, norm, logits."""
    lm = text_model(model)
    taps: dict[str, torch.Tensor] = {}
    handles = []

    def keep(name):
        def hook(_module, _inputs, output):
            tensor = output[0] if isinstance(output, tuple) else output
            taps[name] = tensor.detach()[0].clone()

        return hook

    handles.append(lm.embed_tokens.register_forward_hook(keep("embed")))
    for i, layer in enumerate(lm.layers):
        mixer = layer.linear_attn if layer.block_type == "linear_attention" else layer.self_attn
        handles.append(mixer.register_forward_hook(keep(f"layer.{i}.mixer")))
        handles.append(layer.register_forward_hook(keep(f"layer.{i}")))
    handles.append(lm.norm.register_forward_hook(keep("norm")))
    try:
        out = model(input_ids=ids[None], use_cache=False, output_hidden_states=True)
    finally:
        for handle in handles:
            handle.remove()
    taps["logits"] = out.logits[0].detach().clone()

    # The hooks must agree with HF's own hidden_states: [embed, layer 0 .. n-2, final-normed].
    hidden = [h[0] for h in out.hidden_states]
    n_layers = len(lm.layers)
    assert len(hidden) == n_layers + 1
    assert torch.equal(hidden[0], taps["embed"])
    for i in range(n_layers - 1):
        assert torch.equal(hidden[i + 1], taps[f"layer.{i}"]), f"hook for layer {i} disagrees with hidden_states"
    assert torch.equal(hidden[n_layers], taps["norm"])
    return taps


@torch.no_grad()
def full_logits(model: nn.Module, ids: torch.Tensor) -> torch.Tensor:
    """Uncached logits [L, V] for 1-D ids."""
    return model(input_ids=ids[None], use_cache=False).logits[0].clone()


@torch.no_grad()
def prefill(model: nn.Module, ids: torch.Tensor):
    """Cached prefill of 1-D ids. Returns (logits [L, V], cache)."""
    out = model(input_ids=ids[None], use_cache=True)
    return out.logits[0].clone(), out.past_key_values


@torch.no_grad()
def greedy_decode(model: nn.Module, cache, last_logits: torch.Tensor, steps: int):
    """`steps` single-token calls with the HF cache; step j feeds argmax of the previous logits row.
    Returns (fed ids I64 [steps], logits [steps, V])."""
    fed, rows = [], []
    row = last_logits
    for _ in range(steps):
        token = int(torch.argmax(row))
        out = model(input_ids=torch.tensor([[token]]), past_key_values=cache, use_cache=True)
        row = out.logits[0, -1].clone()
        fed.append(token)
        rows.append(row)
    logits = torch.stack(rows) if rows else last_logits.new_zeros((0, last_logits.shape[-1]))
    return torch.tensor(fed, dtype=torch.int64), logits


def snapshot_cache(model: nn.Module, cache) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Copies the per-layer states of a DynamicCache (batch dim dropped).

    Linear-attention layers (LinearAttentionLayer): conv_states[0] [conv_dim, K] and recurrent_states[0] [Hv, Dk, Dv].
    Full-attention layers (DynamicLayer): keys / values [Hkv, T, head_dim] (K after k_norm and RoPE)."""
    cfg = text_config(model)
    tensors: dict[str, torch.Tensor] = {}
    for i, layer_type in enumerate(cfg.layer_types):
        layer = cache.layers[i]
        if layer_type == "linear_attention":
            assert isinstance(layer, LinearAttentionLayer), type(layer)
            tensors[f"{i}.conv_state"] = layer.conv_states[0][0].detach().clone()
            tensors[f"{i}.recurrent_state"] = layer.recurrent_states[0][0].detach().clone()
        else:
            assert isinstance(layer, DynamicLayer) and not isinstance(layer, LinearAttentionLayer), type(layer)
            tensors[f"{i}.key"] = layer.keys[0].detach().clone()
            tensors[f"{i}.value"] = layer.values[0].detach().clone()
    read = {
        "linear_attention": "cache.layers[i] is transformers.cache_utils.LinearAttentionLayer: "
        ".conv_states[0][0] -> conv_state, .recurrent_states[0][0] -> recurrent_state (fp32)",
        "full_attention": "cache.layers[i] is transformers.cache_utils.DynamicLayer: "
        ".keys[0] -> key, .values[0] -> value",
    }
    return tensors, read


def min_top2_margin(rows: torch.Tensor) -> float:
    """Smallest gap between the best and second-best logit over rows [N, V]; a greedy step whose gap is
    below the comparison tolerance could legitimately pick another token in a different implementation."""
    top2 = torch.topk(rows, 2, dim=-1).values
    return float((top2[:, 0] - top2[:, 1]).min())


def random_ids(seed: int, length: int, high: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, high, (length,), generator=gen, dtype=torch.int64)


# ---------------------------------------------------------------------------------------------------
# float64 reference: how much of a golden number is f32 rounding noise.
#
# A random hybrid model can amplify f32 rounding a lot (the GDN gated RMSNorm divides by rms(o), which is
# small for some rows), so two correct f32 implementations may disagree by more than the parity tolerance.
# `f64_logits` recomputes logits with every op in float64 (HF's forward hard-casts the gated delta rule and
# the RMSNorms to f32, so those are swapped for float64 versions of the same math); the gap between HF f32
# and this reference is the noise floor each fixture records and bounds.


def gated_delta_rule_f64(query, key, value, g, beta, initial_state=None, output_final_state=False,
                          use_qk_l2norm_in_kernel=False, chunk_size=64, **_):
    """spec §3.2 recurrence, in the dtype of the inputs (float64 here); same signature as HF's rules."""
    out_dtype = query.dtype
    num_k_heads, num_v_heads = key.shape[2], value.shape[2]
    if num_k_heads != num_v_heads:
        query = query.repeat_interleave(num_v_heads // num_k_heads, dim=2)
        key = key.repeat_interleave(num_v_heads // num_k_heads, dim=2)
    query, key, value, beta, g = [x.transpose(1, 2).to(torch.float64) for x in (query, key, value, beta, g)]
    if use_qk_l2norm_in_kernel:
        query, key = qwen35.l2norm(query), qwen35.l2norm(key)
    query = query / query.shape[-1] ** 0.5
    batch, heads, length, k_dim = key.shape
    state = (torch.zeros(batch, heads, k_dim, value.shape[-1], dtype=torch.float64)
             if initial_state is None else initial_state.to(torch.float64))
    out = torch.zeros(batch, heads, length, value.shape[-1], dtype=torch.float64)
    for t in range(length):
        state = state * g[:, :, t].exp()[..., None, None]
        predicted = (state * key[:, :, t, :, None]).sum(-2)
        delta = (value[:, :, t] - predicted) * beta[:, :, t, None]
        state = state + key[:, :, t, :, None] * delta[:, :, None, :]
        out[:, :, t] = (state * query[:, :, t, :, None]).sum(-2)
    return out.transpose(1, 2).contiguous().to(out_dtype), (state if output_final_state else None)


def rms_norm_f64(self, x):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * (1.0 + self.weight)


def gated_rms_norm_f64(self, x, gate):
    x = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.variance_epsilon)
    return self.weight * x * nn.functional.silu(gate)


@contextlib.contextmanager
def patched(replacements: list[tuple[object, str, object]]):
    """Sets each (owner, attribute, replacement) for the duration of the block, then restores them."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in replacements]
    try:
        for owner, name, replacement in replacements:
            setattr(owner, name, replacement)
        yield
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)


@torch.no_grad()
def f64_logits(model: nn.Module, ids: torch.Tensor) -> torch.Tensor:
    """Uncached logits [L, V] of a float64 copy of `model`, with no float32 step left in the text path
    (except RoPE cos/sin, which HF builds in f32 by definition)."""
    model64 = copy.deepcopy(model).to(torch.float64)
    with patched([
        (qwen35, "torch_chunk_gated_delta_rule", gated_delta_rule_f64),
        (qwen35, "torch_recurrent_gated_delta_rule", gated_delta_rule_f64),
        (qwen35.Qwen3_5RMSNorm, "forward", rms_norm_f64),
        (qwen35.Qwen3_5RMSNormGated, "forward", gated_rms_norm_f64),
    ]):
        return model64(input_ids=ids[None], use_cache=False).logits[0].clone()
