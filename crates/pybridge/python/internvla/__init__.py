"""internvla: InternVLA-A1.5 robot policies from Python, on the Rust runtime.

>>> import internvla, numpy as np
>>> policy = internvla.Policy.load("tests/fixtures/policy/tiny_a15_f32")
>>> chunk = policy.infer({"image": frame}, state, "pick up the cube", seed=0)
>>> chunk.actions.shape, chunk.header["timings_ms"]["total"]

``Policy.infer`` runs exactly the path of ``internvla act`` (same preprocessing, prompt, model,
post-processing); ``Policy.prepare`` and ``Policy.taps`` expose what the model sees and its named
intermediates for validation against the PyTorch reference. ``Qwen35``, ``PromptBuilder``,
``state_bins`` and ``FastTokenizer`` are the building blocks.
"""

from ._errors import (
    AssetNotFoundError,
    BundleError,
    Error,
    FollowerError,
    InputError,
    InputTypeError,
    ModelError,
    ServiceError,
    ServiceTimeoutError,
)
from ._native import (
    ActionChunk,
    FastTokenizer,
    Follower,
    Policy,
    PromptBuilder,
    Qwen35,
    ServiceClient,
    __version__,
    replay,
    state_bins,
)

__all__ = [
    "ActionChunk",
    "AssetNotFoundError",
    "BundleError",
    "Error",
    "FastTokenizer",
    "Follower",
    "FollowerError",
    "InputError",
    "InputTypeError",
    "ModelError",
    "Policy",
    "PromptBuilder",
    "Qwen35",
    "ServiceClient",
    "ServiceError",
    "ServiceTimeoutError",
    "__version__",
    "replay",
    "state_bins",
]
