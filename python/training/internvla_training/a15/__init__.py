"""PyTorch reference of the InternVLA-A1.5 policy (spec/official_model.md), the official checkpoint
layout and the eval-time input/output chain. The Rust runtime (`internvla act`) is checked against it.

- `model`: configs, the network (`PolicyNet`, whose state_dict is the checkpoint), rotary modes,
  seeded re-randomization, and the forward pieces (time embedding, t schedules, gated attention over
  [prefix ; own] K/V, Gated DeltaNet continued from a state).
- `processing`: embodiment.toml, stats and normalisation, resize-with-pad, the Qwen3-VL processor.
- `policy`: `A15Policy` (prepare → `Prepared`, prefix, expert loop, Euler sampler, post-processing).
- `bundle`: export / create / load a bundle in the official layout, stored dtypes, VLM assets.
- `float64`: the float64 twin that measures how far a golden number is from exact arithmetic.

Everything is computed in float32 (weights stored as bf16 are upcast on load), single-threaded, with
the pure-PyTorch fallbacks of transformers 5.23.0. The names below are the public API
(`from internvla_training import a15`, then `a15.create_bundle(...)`).
"""

from .bundle import (
    POLICY_CONFIG_DEFAULTS,
    BundleSpec,
    create_bundle,
    export_bundle,
    load_bundle,
    stored_dtype,
    write_vlm_assets,
)
from .float64 import float64_reference
from .model import (
    FULL,
    LINEAR,
    InitScales,
    PolicyNet,
    build_net,
    expert_config,
    gated_attention,
    gdn_with_state,
    randomize,
    resized_vocab,
    schedule_times,
    set_rotary,
    time_embedding,
)
from .policy import MASK_NEG, MAX_VIEWS, A15Policy, ExpertOptions, Prefix, Prepared
from .processing import (
    IMAGE_SIZE,
    NORM_EPS,
    Embodiment,
    Observation,
    bilinear,
    feature_stats,
    load_processor,
    normalize,
    resize_with_pad,
    u8_to_float,
    unnormalize,
)

__all__ = [
    "FULL", "IMAGE_SIZE", "LINEAR", "MASK_NEG", "MAX_VIEWS", "NORM_EPS", "POLICY_CONFIG_DEFAULTS",
    "A15Policy", "BundleSpec", "Embodiment", "ExpertOptions", "InitScales", "Observation", "PolicyNet", "Prefix",
    "Prepared", "bilinear", "build_net", "create_bundle", "expert_config", "export_bundle", "feature_stats",
    "float64_reference", "gated_attention", "gdn_with_state", "load_bundle", "load_processor", "normalize",
    "randomize", "resize_with_pad", "resized_vocab", "schedule_times", "set_rotary", "stored_dtype",
    "time_embedding", "u8_to_float", "unnormalize", "write_vlm_assets",
]
