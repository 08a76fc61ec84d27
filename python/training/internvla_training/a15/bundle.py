"""The official checkpoint layout of an A1.5 bundle (spec/official_model.md §1.1, §1.3, §2): writing
one from a policy, making a seeded random one, and loading one.

- §1.1: config.json carries the policy config keys of `POLICY_CONFIG_DEFAULTS`.
- §1.3: `<robot_action_0..2047>` are added after the base tokenizer (ids base_len + k); the VLM
  config.json keeps the pre-resize vocab_size, so a loader takes the row count from the tensor.
- §2: tensor names (`model.qwen3_5_with_expert.qwen3_5.*`, `…action_expert.*`, `model.action_*`, …),
  written with `safetensors.torch.save_model` as the official code does (the tied embedding is then
  stored only as `…qwen3_5.lm_head.weight`), and the stored dtypes of §2.4 for `dtype: bfloat16`.
- vlm/: Qwen3.5 config.json, tokenizer files, chat template, preprocessor_config.json.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
from pathlib import Path

import safetensors.torch
import torch
from transformers import AutoTokenizer, Qwen3_5Config

from internvla_ref.prompt import NUM_ACTION_TOKENS, ensure_action_tokens

from .model import InitScales, build_net, randomize, resized_vocab
from .policy import A15Policy
from .processing import Embodiment

# Keys of §1.1 that the official config.json carries, with their defaults.
POLICY_CONFIG_DEFAULTS = {
    "type": "internvla_a1_5",
    "vlm_model_name_or_path": "vlm",
    "action_expert_hidden_size": 1024,
    "action_expert_intermediate_size": 3072,
    "dtype": "bfloat16",
    "chunk_size": 50,
    "n_action_steps": 50,
    "max_state_dim": 32,
    "max_action_dim": 32,
    "num_inference_steps": 10,
    "min_period": 4e-3,
    "max_period": 4.0,
    "time_sampling_beta_alpha": 1.5,
    "time_sampling_beta_beta": 1.0,
    "time_sampling_scale": 0.999,
    "time_sampling_offset": 0.001,
    "num_learnable_tokens": 50,
    "tokenize_state": True,
    "action_token_min": 248077,
    "action_token_max": 250124,
    "block_action_attend_fast_tokens": True,
    "knowledge_insulation": False,
    "action_loss_only": False,
    "inference_backend": "standard",
    "inference_action_type": "fm",
    "image_resolution": [224, 224],
    "empty_cameras": 0,
    "num_video_frames": 4,
    "video_loss_weight": 1.0,
    "freeze_wan_dit": True,
    "freeze_learnable_tokens": True,
    "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "IDENTITY", "ACTION": "IDENTITY"},
    "input_features": {},
    "output_features": {"action": {"type": "ACTION", "shape": [32]}},
}


def stored_dtype(name: str, tensor: torch.Tensor, policy_dtype: str) -> torch.dtype:
    """§2.4 (M 414-433): with dtype bfloat16, `qwen3_5_with_expert` is stored BF16 except params whose
    name contains input_layernorm / post_attention_layernorm / model.norm (i.e. language_model.norm);
    the heads and learnable tokens stay F32; int buffers keep their type."""
    if not tensor.is_floating_point():
        return tensor.dtype
    if policy_dtype == "float32":
        return torch.float32
    assert policy_dtype == "bfloat16", policy_dtype
    inner = "model.qwen3_5_with_expert."
    if not name.startswith(inner):
        return torch.float32
    rel = name[len(inner):]
    if any(key in rel for key in ("input_layernorm", "post_attention_layernorm", "model.norm")):
        return torch.float32
    return torch.bfloat16


@torch.no_grad()
def export_bundle(policy: A15Policy, out_dir: Path) -> None:
    """Writes the official layout: config.json, model.safetensors (save_model of the policy module,
    stored dtypes per §2.4), stats.json, embodiment.toml and vlm/ (Qwen3.5 config.json, tokenizer,
    chat template, preprocessor_config.json)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    net = copy.deepcopy(policy.net)
    for name, param in net.named_parameters():
        param.data = param.data.to(stored_dtype(name, param, policy.config["dtype"]))
    safetensors.torch.save_model(net, str(out_dir / "model.safetensors"))
    (out_dir / "config.json").write_text(json.dumps(policy.config, indent=2) + "\n")
    (out_dir / "stats.json").write_text(json.dumps(policy.stats, indent=2) + "\n")
    (out_dir / "embodiment.toml").write_text(policy.embodiment.to_toml())
    vlm_out = out_dir / "vlm"
    vlm_out.mkdir(exist_ok=True)
    (vlm_out / "config.json").write_text(json.dumps(policy.vlm_config_dict, indent=2) + "\n")
    src = policy.vlm_dir
    for name in ("tokenizer.json", "tokenizer_config.json", "chat_template.jinja", "preprocessor_config.json"):
        if (src / name).resolve() != (vlm_out / name).resolve():
            shutil.copyfile(src / name, vlm_out / name)


@dataclasses.dataclass
class BundleSpec:
    """Everything that defines a tiny random bundle."""
    seed: int
    text: dict  # Qwen3.5 text config (vocab_size = the pre-resize size written to vlm/config.json)
    vision: dict  # Qwen3.5 vision config
    processor: dict  # preprocessor_config.json: size, patch_size, temporal_patch_size, merge_size, mean, std
    expert_hidden: int
    expert_intermediate: int
    dtype: str  # "bfloat16" (mixed stored dtypes, bf16 rotary) or "float32"
    embodiment: Embodiment
    stats: dict
    scales: InitScales = dataclasses.field(default_factory=InitScales)
    wan_dim: int = 24


def write_vlm_assets(text: dict, vision: dict, processor: dict, vlm_dir: Path, tokenizer_dir: Path) -> dict:
    """vlm/: tokenizer files copied from `tokenizer_dir`, preprocessor_config.json (`processor`: size,
    patch_size, temporal_patch_size, merge_size, optional image_mean / image_std), and the VLM config.json
    of the `text` / `vision` configs with the special-token ids of that tokenizer. Returns the config dict."""
    vlm_dir.mkdir(parents=True, exist_ok=True)
    for name in ("tokenizer.json", "tokenizer_config.json", "chat_template.jinja"):
        if (Path(tokenizer_dir) / name).resolve() != (vlm_dir / name).resolve():
            shutil.copyfile(Path(tokenizer_dir) / name, vlm_dir / name)
    pre = {"size": processor["size"], "patch_size": processor["patch_size"],
           "temporal_patch_size": processor["temporal_patch_size"], "merge_size": processor["merge_size"],
           "image_mean": processor.get("image_mean", [0.5, 0.5, 0.5]),
           "image_std": processor.get("image_std", [0.5, 0.5, 0.5]),
           "processor_class": "Qwen3VLProcessor", "image_processor_type": "Qwen2VLImageProcessorFast"}
    (vlm_dir / "preprocessor_config.json").write_text(json.dumps(pre, indent=2) + "\n")
    tok = AutoTokenizer.from_pretrained(str(vlm_dir))
    ids = {key: tok.convert_tokens_to_ids(tokstr) for key, tokstr in (
        ("image_token_id", "<|image_pad|>"), ("video_token_id", "<|video_pad|>"),
        ("vision_start_token_id", "<|vision_start|>"), ("vision_end_token_id", "<|vision_end|>"))}
    assert all(isinstance(v, int) and v < len(tok) for v in ids.values()), ids
    text = dict(text)
    text.setdefault("eos_token_id", tok.convert_tokens_to_ids("<|im_end|>"))
    cfg = Qwen3_5Config(text_config=text, vision_config=dict(vision), tie_word_embeddings=text.get(
        "tie_word_embeddings", True), architectures=["Qwen3_5ForConditionalGeneration"], **ids)
    cfg_dict = cfg.to_dict()
    (vlm_dir / "config.json").write_text(json.dumps(cfg_dict, indent=2) + "\n")
    return cfg_dict


def create_bundle(spec: BundleSpec, out_dir: Path, tokenizer_dir: Path) -> A15Policy:
    """Builds a seeded random policy, exports it in the official layout and loads it back (so every
    golden number comes from what the files hold, bf16 rounding included)."""
    out_dir = Path(out_dir)
    vlm_dir = out_dir / "vlm"
    vlm_cfg_dict = write_vlm_assets(spec.text, spec.vision, spec.processor, vlm_dir, tokenizer_dir)
    tok = AutoTokenizer.from_pretrained(str(vlm_dir))
    base_len = len(tok)
    action_min = ensure_action_tokens(tok)
    assert action_min == base_len
    action_max = action_min + NUM_ACTION_TOKENS - 1
    n_state = spec.embodiment.state_dim
    policy_cfg = dict(POLICY_CONFIG_DEFAULTS)
    policy_cfg.update({
        "action_expert_hidden_size": spec.expert_hidden, "action_expert_intermediate_size": spec.expert_intermediate,
        "dtype": spec.dtype, "action_token_min": action_min, "action_token_max": action_max,
        "input_features": {"observation.state": {"type": "STATE", "shape": [n_state]},
                           **{f"observation.images.image{i}": {"type": "VISUAL", "shape": [3, 224, 224]}
                              for i in range(len(spec.embodiment.cameras))}},
    })
    rows = resized_vocab(len(tok), action_max, spec.text["vocab_size"])
    torch.manual_seed(spec.seed)
    net = build_net(policy_cfg, vlm_cfg_dict, rows, spec.wan_dim)
    randomize(net, spec.seed, spec.scales)
    policy = A15Policy(net, policy_cfg, vlm_cfg_dict, spec.embodiment, spec.stats, vlm_dir)
    export_bundle(policy, out_dir)
    return load_bundle(out_dir)


def load_bundle(bundle_dir: Path, vlm_dir: Path | None = None, rotary: str | None = None) -> A15Policy:
    """Reads a bundle in the official layout; weights are upcast to float32."""
    bundle_dir = Path(bundle_dir)
    policy_cfg = json.loads((bundle_dir / "config.json").read_text())
    if policy_cfg.get("type") != "internvla_a1_5":
        raise ValueError(f"config type {policy_cfg.get('type')!r}, expected internvla_a1_5")
    vlm_dir = Path(vlm_dir) if vlm_dir is not None else bundle_dir / policy_cfg["vlm_model_name_or_path"]
    vlm_cfg_dict = json.loads((vlm_dir / "config.json").read_text())
    tensors = safetensors.torch.load_file(str(bundle_dir / "model.safetensors"))
    prefix = "model.qwen3_5_with_expert.qwen3_5."
    embed = tensors.get(prefix + "lm_head.weight", tensors.get(prefix + "model.language_model.embed_tokens.weight"))
    wan = tensors["model.learnable_to_wan_proj.weight"].shape[0]
    net = build_net(policy_cfg, vlm_cfg_dict, embed.shape[0], wan)
    state = {k: (v.to(torch.float32) if v.is_floating_point() else v) for k, v in tensors.items()}
    tied = prefix + "model.language_model.embed_tokens.weight"
    if tied not in state:
        state[tied] = state[prefix + "lm_head.weight"]
    if prefix + "lm_head.weight" not in state:
        state[prefix + "lm_head.weight"] = state[tied]
    missing, unexpected = net.load_state_dict(state, strict=False)
    assert not missing and not unexpected, (missing, unexpected)
    embodiment = Embodiment.from_toml((bundle_dir / "embodiment.toml").read_text())
    stats = json.loads((bundle_dir / "stats.json").read_text())
    return A15Policy(net, policy_cfg, vlm_cfg_dict, embodiment, stats, vlm_dir, rotary)
