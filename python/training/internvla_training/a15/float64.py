"""The float64 reference of the A1.5 policy: how far a golden number is from exact arithmetic.

`float64_reference(policy)` gives a float64 twin of a policy with transformers' hard f32 casts (gated
delta rule, RMSNorm, gated RMSNorm, eager softmax, vision rotary, the GDN forward) swapped for float64
versions of the same math; the fixture scripts and tests bound the gap between the f32 goldens and it.
"""

from __future__ import annotations

import contextlib
import copy

import torch
import torch.nn.functional as F
from transformers.models.qwen3_5 import modeling_qwen3_5 as qwen35

from .. import qwen35_tiny
from .model import gdn_with_state
from .policy import A15Policy


def _eager_attention_f64(module, query, key, value, attention_mask, scaling, dropout=0.0, **_):
    key = qwen35.repeat_kv(key, module.num_key_value_groups)
    value = qwen35.repeat_kv(value, module.num_key_value_groups)
    weights = torch.matmul(query, key.transpose(2, 3)) * scaling
    if attention_mask is not None:
        weights = weights + attention_mask
    weights = F.softmax(weights, dim=-1, dtype=query.dtype)
    return torch.matmul(weights, value).transpose(1, 2).contiguous(), weights


def _rotary_vision_f64(q, k, cos, sin):
    cos, sin = cos.unsqueeze(-2).to(q.dtype), sin.unsqueeze(-2).to(q.dtype)
    return (q * cos) + (qwen35.rotate_half(q) * sin), (k * cos) + (qwen35.rotate_half(k) * sin)


def _gdn_forward_f64(self, hidden_states, cache_params=None, attention_mask=None, **_):
    """Qwen3_5GatedDeltaNet.forward without its f32 casts; only ever called from zero state here
    (the prefix and the expert's GDN layers), so a cache is not written."""
    if cache_params is not None and cache_params.has_previous_state(self.layer_idx):
        raise RuntimeError("the float64 GDN forward does not continue from a cache")
    return gdn_with_state(self, hidden_states, None, None)[0]


@contextlib.contextmanager
def float64_reference(policy: A15Policy):
    """A float64 copy of the policy, to be run with dtype=torch.float64. RoPE cos/sin stay built from
    f32 angles (as transformers defines them); the time embedding is float64 and, with float64 x_t,
    not cast."""
    twin = copy.copy(policy)
    twin.net = copy.deepcopy(policy.net).to(torch.float64)
    with qwen35_tiny.patched([
        (qwen35, "torch_chunk_gated_delta_rule", qwen35_tiny.gated_delta_rule_f64),
        (qwen35, "torch_recurrent_gated_delta_rule", qwen35_tiny.gated_delta_rule_f64),
        (qwen35, "eager_attention_forward", _eager_attention_f64),
        (qwen35, "apply_rotary_pos_emb_vision", _rotary_vision_f64),
        (qwen35.Qwen3_5RMSNorm, "forward", qwen35_tiny.rms_norm_f64),
        (qwen35.Qwen3_5RMSNormGated, "forward", qwen35_tiny.gated_rms_norm_f64),
        (qwen35.Qwen3_5GatedDeltaNet, "forward", _gdn_forward_f64),
    ]):
        yield twin
