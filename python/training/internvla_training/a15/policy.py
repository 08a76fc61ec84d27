"""`A15Policy`: a loaded bundle and the eval-time forward of spec/official_model.md §3-§5.

- §5: `prepare` turns an `Observation` into the model inputs (`Prepared`): views resized with pad in
  slot order, the Qwen3-VL pixel patches, the normalised state and its bins, the chat prompt and its
  ids, the mRoPE positions of `get_rope_index`.
- §3: the prefix runs once (causal, mRoPE positions), keeping the K/V of the full-attention layers
  after k_norm and RoPE; the expert runs as an explicit layer loop (like the optimized backend, but
  with the standard backend's eager attention): GDN layers call the expert's own `linear_attn` with no
  cache (zero conv and recurrent state) over the 100 suffix tokens; full-attention layers use the
  expert's q/k/v/norms/gate/o_proj and one softmax over [prefix K/V ; own K/V] under the block-causal
  mask; expert positions = per-axis max prefix position + 1 + j.
- §4: x = noise at t = 1, 10 Euler steps with dt = -0.1; t accumulated in f32 (standard backend) or
  exact f32(1 - k/10) (optimized backend); `action_time_mlp_out(silu(action_time_mlp_in([action_in_proj(x_t)
  ‖ te])))`; v = action_out_proj(expert.norm(out)[:, -50:]). Every step recomputes the foresight tokens
  (official); `cache_foresight=True` computes their K/V and GDN state once (what a runtime would do).
- §5 output: `postprocess` (un-reorder, unnormalise, optional clip to stats, delta → absolute, gripper
  clip).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from transformers.cache_utils import DynamicCache, LinearAttentionLayer

from internvla_ref import prompt
from internvla_ref.state import state_bins

from .model import FULL, LINEAR, PolicyNet, gated_attention, gdn_with_state, schedule_times, set_rotary, time_embedding
from .processing import (
    Embodiment,
    Observation,
    feature_stats,
    load_processor,
    normalize,
    resize_with_pad,
    u8_to_float,
    unnormalize,
)

MAX_VIEWS = 3
MASK_NEG = -2.3819763e38  # big_vision's additive "blocked" value (utils/constants.py)


@dataclasses.dataclass
class Prepared:
    """The model inputs of one observation (`A15Policy.prepare`); tensors keep the batch dim of 1."""
    cameras: list[str]  # the cameras given, in slot order
    padded: list[torch.Tensor]  # per view: [3, 224, 224] after resize-with-pad
    pixel_values: torch.Tensor  # [N, C·T·P·P] from the Qwen image processor
    image_grid_thw: torch.Tensor  # [views, 3]
    state: np.ndarray  # raw state, float32 [D_raw]
    state_normalized: np.ndarray  # normalised, zero-padded to max_state_dim, original order
    state_bins: np.ndarray  # int64 [max_state_dim]
    prompt_text: str  # the rendered chat prompt (before image pad expansion)
    input_ids: torch.Tensor  # [1, P]
    mm_token_type_ids: torch.Tensor  # [1, P]
    positions: torch.Tensor  # [3, 1, P] mRoPE positions


@dataclasses.dataclass
class Prefix:
    kv: dict[int, tuple[torch.Tensor, torch.Tensor]]  # full-attention layer → (K, V) [B, Hkv, P, hd]
    max_position: torch.Tensor  # [3, B] per-axis max prefix position
    length: int
    image_features: torch.Tensor  # [n_image_tokens, H]
    gdn_cache: dict[int, tuple[torch.Tensor, torch.Tensor]]  # VLM GDN (conv, recurrent), for a bug check only


@dataclasses.dataclass
class ExpertOptions:
    """Deliberate deviations, used only to show what the fixtures detect."""
    foresight_sees_actions: bool = False  # mask bug: foresight rows see the action columns
    position_start: str = "max_plus_one"  # or "length": positions continue at P (a common bug)
    gdn_from_vlm: bool = False  # stock-transformers behaviour: expert GDN seeded from the VLM cache


class A15Policy:
    """A loaded bundle: the network, its configs, the embodiment, the stats and the processor."""

    def __init__(self, net: PolicyNet, policy_cfg: dict, vlm_cfg_dict: dict, embodiment: Embodiment, stats: dict,
                 vlm_dir: Path, rotary: str | None = None):
        self.net = net.eval()
        self.config = policy_cfg
        self.vlm_config_dict = vlm_cfg_dict  # the VLM config.json as written (pre-resize vocab)
        self.embodiment = embodiment
        self.stats = stats
        self.vlm_dir = Path(vlm_dir)
        self.processor, self.action_token_min = load_processor(self.vlm_dir)
        self.rotary = rotary or ("bf16" if policy_cfg["dtype"] == "bfloat16" else "exact")
        set_rotary(self.net, self.rotary)
        self.state_stats = feature_stats(stats, embodiment.robot, embodiment.state_features)
        self.action_stats = feature_stats(stats, embodiment.robot, embodiment.action_features)
        for key, st in (("state", self.state_stats), ("action", self.action_stats)):
            want = embodiment.state_dim if key == "state" else embodiment.action_dim
            if st["mean"].shape[0] != want:
                raise ValueError(f"{key} stats have {st['mean'].shape[0]} dims, the embodiment {want}")

    # ---- input chain (§5)
    def prepare(self, obs: Observation) -> Prepared:
        emb = self.embodiment
        unknown = [name for name in obs.views if name not in emb.cameras]
        if unknown:
            raise ValueError(f"unknown camera {unknown[0]!r}; known cameras: {emb.cameras}")
        if not obs.views or len(obs.views) > MAX_VIEWS:
            raise ValueError(f"{len(obs.views)} views given, expected 1..{MAX_VIEWS}")
        state = np.asarray(obs.state, dtype=np.float32).reshape(-1)
        if state.shape[0] != emb.state_dim:
            raise ValueError(f"state has {state.shape[0]} dims, the embodiment expects {emb.state_dim}")
        if not np.all(np.isfinite(state)):
            raise ValueError("state is not finite")
        names = [c for c in emb.cameras if c in obs.views]  # slot order
        padded = [resize_with_pad(u8_to_float(obs.views[c])) for c in names]
        max_dim = self.config["max_state_dim"]
        normalized = np.zeros(max_dim, dtype=np.float32)
        normalized[: emb.state_dim] = normalize(state, self.state_stats, emb.normalization)
        bins = np.asarray(state_bins(normalized, max_dim), dtype=np.int64)
        user = prompt.user_text(obs.task, normalized, emb.control_mode, max_state_dim=max_dim)
        text = self.processor.apply_chat_template(prompt.messages(len(padded), user), tokenize=False,
                                                  add_generation_prompt=True)
        enc = self.processor(text=[text], images=padded, do_rescale=False, return_tensors="pt", padding=False)
        ids, mm = enc["input_ids"], enc["mm_token_type_ids"]
        grid = enc["image_grid_thw"]
        positions, _ = self.net.vlm.model.get_rope_index(ids, mm, image_grid_thw=grid)
        return Prepared(cameras=names, padded=padded, pixel_values=enc["pixel_values"], image_grid_thw=grid,
                        state=state, state_normalized=normalized, state_bins=bins, prompt_text=text,
                        input_ids=ids, mm_token_type_ids=mm, positions=positions)

    # ---- prefix (§3.5)
    @torch.no_grad()
    def run_prefix(self, pre: Prepared, dtype=torch.float32) -> Prefix:
        vlm = self.net.vlm
        cache = DynamicCache(config=vlm.config.text_config)
        pixel_values = pre.pixel_values.to(dtype)
        features = torch.cat(vlm.model.get_image_features(pixel_values, pre.image_grid_thw).pooler_output, dim=0)
        vlm.model(input_ids=pre.input_ids, pixel_values=pixel_values, image_grid_thw=pre.image_grid_thw,
                  mm_token_type_ids=pre.mm_token_type_ids, position_ids=pre.positions, past_key_values=cache,
                  use_cache=True)
        return self.prefix_from_cache(cache, pre.positions.amax(dim=-1), pre.input_ids.shape[1], features)

    def prefix_from_cache(self, cache: DynamicCache, max_position: torch.Tensor, length: int,
                          image_features: torch.Tensor | None) -> Prefix:
        """The K/V the expert reads (full-attention layers, after k_norm and RoPE) from a VLM forward's
        cache; the trainer calls it on its own (grad-carrying) prefix forward."""
        kv, gdn = {}, {}
        for i, kind in enumerate(self.net.vlm.config.text_config.layer_types):
            layer = cache.layers[i]
            if kind == FULL:
                kv[i] = (layer.keys.clone(), layer.values.clone())
            elif isinstance(layer, LinearAttentionLayer) and layer.recurrent_states[0] is not None:
                gdn[i] = (layer.conv_states[0][:, :, 1:].clone(), layer.recurrent_states[0].clone())
        return Prefix(kv=kv, max_position=max_position, length=length, image_features=image_features, gdn_cache=gdn)

    # ---- suffix (§4)
    def foresight(self) -> torch.Tensor:
        m = self.net.model
        return m.learnable_tokens_in_proj(m.learnable_tokens)

    def action_tokens(self, x_t: torch.Tensor, t: torch.Tensor):
        """Returns (time-MLP output [B, 50, He], te [B, He] in the dtype of x_t)."""
        m = self.net.model
        width = self.net.expert.config.hidden_size
        te = time_embedding(t.reshape(-1).expand(x_t.shape[0]), width, self.config["min_period"],
                            self.config["max_period"]).to(x_t.dtype)
        a = m.action_in_proj(x_t)
        h = torch.cat([a, te[:, None, :].expand(-1, a.shape[1], -1)], dim=-1)
        return m.action_time_mlp_out(F.silu(m.action_time_mlp_in(h))), te

    def suffix_positions(self, prefix: Prefix, start: int, count: int, opts: ExpertOptions) -> torch.Tensor:
        """§3.4: per axis, max prefix position + 1 + j (j counts from the first foresight token)."""
        if opts.position_start == "length":
            base = torch.full_like(prefix.max_position, prefix.length - 1)
        else:
            base = prefix.max_position
        j = torch.arange(start, start + count, dtype=base.dtype)
        return base[:, :, None] + 1 + j[None, None, :]

    def suffix_mask(self, prefix_len: int, n_foresight: int, n_actions: int, batch: int, dtype,
                    opts: ExpertOptions) -> torch.Tensor:
        """§3.3 via make_att_2d_masks: att = [1, 0×49, 1, 0×49]; key k visible to query q iff
        cumsum_k ≤ cumsum_q; every prefix column visible. Additive 0 / -2.3819763e38, [B, 1, S, P+S]."""
        att = torch.zeros(n_foresight + n_actions, dtype=torch.int64)
        att[0] = 1
        att[n_foresight] = 1
        cum = att.cumsum(0)
        visible = cum[None, :] <= cum[:, None]
        if opts.foresight_sees_actions:
            visible[:n_foresight, :] = True
        visible = torch.cat([torch.ones(len(att), prefix_len, dtype=torch.bool), visible], dim=1)
        mask = torch.zeros(visible.shape, dtype=dtype).masked_fill(~visible, MASK_NEG)
        return mask[None, None].expand(batch, 1, -1, -1)

    def run_expert(self, hidden: torch.Tensor, positions: torch.Tensor, kv_before: dict, mask: torch.Tensor | None,
                   gdn_state: dict | None = None, collect: bool = False, taps: dict | None = None):
        """The expert as a layer loop. GDN layers: the expert's own linear_attn without a cache (zero
        state), or continued from `gdn_state`. Full-attention layers: joint softmax over kv_before[i]
        + own K/V. Returns (final-normed hidden, {layer: state or own KV} if collect)."""
        expert = self.net.expert
        cos, sin = expert.rotary_emb(hidden, positions)
        collected = {}
        for i, layer in enumerate(expert.layers):
            residual = hidden
            x = layer.input_layernorm(hidden)
            if layer.block_type == LINEAR:
                if gdn_state is None and not collect:
                    y = layer.linear_attn(x)
                else:
                    conv_prev, rec = gdn_state[i] if gdn_state is not None else (None, None)
                    y, collected[i] = gdn_with_state(layer.linear_attn, x, conv_prev, rec)
            else:
                y, collected[i] = gated_attention(layer.self_attn, x, cos, sin, kv_before[i], mask)
            hidden = residual + y
            hidden = hidden + layer.mlp(layer.post_attention_layernorm(hidden))
            if taps is not None:
                taps[f"layer.{i}"] = hidden
        return expert.norm(hidden), (collected if collect else None)

    @torch.no_grad()
    def velocity(self, prefix: Prefix, x_t: torch.Tensor, t: torch.Tensor, opts: ExpertOptions = ExpertOptions(),
                 taps: dict | None = None) -> torch.Tensor:
        """One official denoise step: the whole 100-token suffix through the expert."""
        return self.suffix_forward(prefix, x_t, t, opts, taps)[0]

    def suffix_forward(self, prefix: Prefix, x_t: torch.Tensor, t: torch.Tensor,
                       opts: ExpertOptions = ExpertOptions(), taps: dict | None = None,
                       prefix_blocked: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The suffix through the expert (no torch.no_grad: the trainer runs it with gradients).
        prefix_blocked [B, P] bool: prefix columns no suffix token may see (training: the FAST span
        from its first token to the end, and padding, M 642-655); None at inference. Returns
        (velocity [B, 50, 32], expert output after its final norm [B, 100, He])."""
        batch = x_t.shape[0]
        fs = self.foresight()[None].expand(batch, -1, -1)
        act, te = self.action_tokens(x_t, t)
        suffix = torch.cat([fs, act], dim=1)
        n_fs, n_act = fs.shape[1], act.shape[1]
        positions = self.suffix_positions(prefix, 0, n_fs + n_act, opts)
        mask = self.suffix_mask(prefix.length, n_fs, n_act, batch, x_t.dtype, opts)
        if prefix_blocked is not None:
            blocked = torch.zeros(mask.shape, dtype=torch.bool)
            blocked[:, 0, :, : prefix.length] = prefix_blocked[:, None, :]
            mask = mask.masked_fill(blocked, MASK_NEG)
        kv_before = {i: [kv] for i, kv in prefix.kv.items()}
        gdn_state = None
        if opts.gdn_from_vlm:
            gdn_state = prefix.gdn_cache
        layer_taps = {} if taps is not None else None
        out, _ = self.run_expert(suffix, positions, kv_before, mask, gdn_state=gdn_state, taps=layer_taps)
        if taps is not None:
            taps.update({"te": te, "foresight": fs, "action_tokens": act, "norm": out, **layer_taps})
        return self.net.model.action_out_proj(out[:, -n_act:]), out

    @torch.no_grad()
    def velocity_standard_backend(self, prefix: Prefix, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Cross-check of `velocity`: the way the official standard backend calls the expert,
        `action_expert.forward(inputs_embeds=suffix, 4D mask, positions, past_key_values=cache)`, with a
        cache that holds the prefix K/V in the full-attention layers and nothing in the GDN layers (so
        they start from zero, as the patched modeling file does)."""
        expert = self.net.expert
        batch = x_t.shape[0]
        fs = self.foresight()[None].expand(batch, -1, -1)
        act, _ = self.action_tokens(x_t, t)
        suffix = torch.cat([fs, act], dim=1)
        opts = ExpertOptions()
        positions = self.suffix_positions(prefix, 0, suffix.shape[1], opts)
        mask = self.suffix_mask(prefix.length, fs.shape[1], act.shape[1], batch, x_t.dtype, opts)
        cache = DynamicCache(config=expert.config)
        for i, (key, value) in prefix.kv.items():
            cache.layers[i].update(key.clone(), value.clone())
        out = expert(inputs_embeds=suffix, attention_mask={FULL: mask, LINEAR: None}, position_ids=positions,
                     past_key_values=cache, use_cache=False).last_hidden_state
        return self.net.model.action_out_proj(out[:, -act.shape[1]:])

    @torch.no_grad()
    def foresight_cache(self, prefix: Prefix, batch: int, dtype) -> dict:
        """Foresight tokens through the expert once: per full layer their K/V, per GDN layer the state
        after them (what a runtime caches per observation)."""
        fs = self.foresight()[None].expand(batch, -1, -1).to(dtype)
        n_fs = fs.shape[1]
        positions = self.suffix_positions(prefix, 0, n_fs, ExpertOptions())
        mask = torch.zeros(batch, 1, n_fs, prefix.length + n_fs, dtype=dtype)
        kv_before = {i: [kv] for i, kv in prefix.kv.items()}
        _, collected = self.run_expert(fs, positions, kv_before, mask, collect=True)
        return collected

    @torch.no_grad()
    def velocity_cached(self, prefix: Prefix, cache: dict, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        act, _ = self.action_tokens(x_t, t)
        n_fs = self.config["num_learnable_tokens"]
        positions = self.suffix_positions(prefix, n_fs, act.shape[1], ExpertOptions())
        kv_before = {i: [kv, cache[i]] for i, kv in prefix.kv.items()}
        gdn_state = {i: s for i, s in cache.items() if i not in prefix.kv}
        out, _ = self.run_expert(act, positions, kv_before, None, gdn_state=gdn_state)
        return self.net.model.action_out_proj(out)

    @torch.no_grad()
    def sample_actions(self, obs: Observation | Prepared, noise: torch.Tensor, schedule: str = "accumulated",
                       cache_foresight: bool = False, opts: ExpertOptions = ExpertOptions(),
                       taps: dict | None = None, dtype=torch.float32) -> dict:
        """§4: Euler from x = noise (t = 1) with dt = -1/steps. Returns {"actions_model" [50, 32]
        (normalised, reordered), "actions" [50, D_raw] (post-processed), "pre", "prefix", "steps"}."""
        pre = obs if isinstance(obs, Prepared) else self.prepare(obs)
        prefix = self.run_prefix(pre, dtype)
        times, dt = schedule_times(schedule, self.config["num_inference_steps"])
        x = noise.to(dtype)[None]
        steps = []
        cache = self.foresight_cache(prefix, 1, dtype) if cache_foresight else None
        for k, t in enumerate(times):
            step_taps = {} if (taps is not None and k == 0) else None
            if cache is not None:
                v = self.velocity_cached(prefix, cache, x, t)
            else:
                v = self.velocity(prefix, x, t, opts, taps=step_taps)
            _, te = self.action_tokens(x, t)
            steps.append({"t": t, "x": x[0].clone(), "velocity": v[0].clone(), "te": te[0].clone(),
                          "taps": step_taps})
            x = x + dt.to(dtype) * v
        actions_model = x[0]
        return {"pre": pre, "prefix": prefix, "steps": steps, "actions_model": actions_model,
                "actions": self.postprocess(actions_model.numpy(), pre.state)}

    # ---- output chain (§5)
    def postprocess(self, actions_model: np.ndarray, raw_state: np.ndarray) -> np.ndarray:
        """[50, 32] normalised, reordered → [50, D_raw]: take the reorder slots, unnormalise with the
        action stats, clip to [min, max] if clip_to_stats, add the raw state on delta dims (= the
        state with its non-delta/gripper entries zeroed), clip gripper dims to [0, 1]."""
        emb = self.embodiment
        a = actions_model[:, emb.action_reorder]
        dt = a.dtype.type
        a = unnormalize(a, self.action_stats, emb.normalization)
        if emb.clip_to_stats:
            a = np.clip(a, self.action_stats["min"].astype(a.dtype), self.action_stats["max"].astype(a.dtype))
        delta = np.asarray(emb.action_delta, dtype=bool)
        if emb.state_dim != emb.action_dim and delta.any():
            raise ValueError("delta actions need a state of the action's dimension")
        state = np.asarray(raw_state, dtype=np.float32).astype(a.dtype)
        a = a + np.where(delta, state, dt(0.0))[None, :]
        if emb.action_gripper:
            a[:, emb.action_gripper] = np.clip(a[:, emb.action_gripper], dt(0.0), dt(1.0))
        return a


