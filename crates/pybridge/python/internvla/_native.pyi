"""Type stubs of the Rust extension (see the docstrings of each object for the full story)."""

from os import PathLike
from typing import Any, Literal, Mapping, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

_Path = str | PathLike[str]
_FloatArray = npt.ArrayLike

class ActionChunk:
    """One action chunk: post-processed ``actions`` [horizon, D], normalized ``actions_model``
    [horizon, 32], and the ``header`` dict (sequence, observation_stamp_ns, dt, horizon,
    bundle_hash, timings_ms, clipped, warnings, status ("ok" | "clipped" | "stale" | "rejected"),
    violations per safety gate, end_effector; a service reply adds request_id, t0_ns, t_ready_ns,
    dt_ns, transport_only). Stale and rejected chunks have ``actions`` of shape [0, D]."""

    @property
    def actions(self) -> npt.NDArray[np.float32]: ...
    @property
    def actions_model(self) -> npt.NDArray[np.float32]: ...
    @property
    def header(self) -> dict[str, Any]: ...

class Policy:
    """A loaded InternVLA-A1.5 policy; thread-safe, the GIL is released while it runs."""

    @staticmethod
    def load(
        bundle: _Path,
        *,
        vlm: _Path | None = None,
        embodiment: _Path | None = None,
        precision: Literal["f32", "bf16", "bf16-fast"] = "f32",
        schedule: Literal["accumulated", "exact"] = "accumulated",
        foresight: Literal["cached", "recompute"] = "cached",
        device: str = "cpu",
        urdf: _Path | None = None,
    ) -> Policy: ...
    def infer(
        self,
        images: Mapping[str, npt.NDArray[np.uint8]],
        state: _FloatArray,
        task: str,
        *,
        noise: _FloatArray | None = None,
        seed: int | None = None,
        stamp_ns: int | None = None,
    ) -> ActionChunk: ...
    def prepare(
        self, images: Mapping[str, npt.NDArray[np.uint8]], state: _FloatArray, task: str
    ) -> dict[str, Any]: ...
    def taps(
        self,
        images: Mapping[str, npt.NDArray[np.uint8]],
        state: _FloatArray,
        task: str,
        *,
        noise: _FloatArray | None = None,
        seed: int | None = None,
    ) -> dict[str, npt.NDArray[np.float32]]: ...
    def replay(
        self, episode: _Path, *, out: _Path | None = None, every: int | None = None, seed: int | None = None
    ) -> dict[str, Any]: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def cameras(self) -> list[str]: ...
    @property
    def bundle_hash(self) -> str: ...

class Qwen35:
    """A Qwen3.5 checkpoint (text or vision-language) in f32."""

    @staticmethod
    def load(dir: _Path) -> Qwen35: ...
    def logits(
        self, ids: Sequence[int] | npt.NDArray[np.integer], images: list[npt.NDArray[np.uint8]] | None = None
    ) -> npt.NDArray[np.float32]: ...

class PromptBuilder:
    """The A1.5 prompt rendered by the model's chat template."""

    @staticmethod
    def load(vlm_dir: _Path, image_tokens: int = 64) -> PromptBuilder: ...
    def render(
        self, task: str, state: _FloatArray, mode: str = "joint", views: int = 1
    ) -> dict[str, Any]: ...

def state_bins(state: _FloatArray, max_state_dim: int = 32) -> list[int]: ...

class FastTokenizer:
    """FAST action tokens (DCT, scale, round, byte-level BPE)."""

    @staticmethod
    def load(dir: _Path) -> FastTokenizer: ...
    @staticmethod
    def fit(
        chunks: list[_FloatArray], *, scale: float = 10.0, vocab_size: int = 1024
    ) -> tuple[FastTokenizer, dict[str, Any]]: ...
    def encode(self, actions: _FloatArray) -> list[int]: ...
    def decode(
        self,
        ids: Sequence[int] | npt.NDArray[np.integer],
        horizon: int,
        dim: int,
        mode: Literal["official", "relaxed", "strict"] = "official",
    ) -> npt.NDArray[np.float32]: ...
    def save(self, dir: _Path) -> None: ...
    @property
    def vocab_size(self) -> int: ...

def replay(
    episode: _Path,
    bundle: _Path,
    *,
    embodiment: _Path | None = None,
    out: _Path | None = None,
    every: int | None = None,
    seed: int | None = None,
    vlm: _Path | None = None,
) -> dict[str, Any]:
    """One MCAP episode through a bundle, exactly as `internvla infer`: writes the output MCAP,
    metrics JSON and plot; returns {"out", "metrics_path", "plot_path", "metrics"}."""


class ServiceClient:
    """A connection to ``internvla serve --name NAME`` (iceoryx2 shared memory). Raises
    ``ServiceError`` when no such service runs or its payload types differ."""

    def __init__(self, name: str, *, timeout_ms: int = 1000) -> None: ...
    def infer(
        self,
        images: Mapping[str, npt.NDArray[np.uint8]],
        state: _FloatArray,
        task: str,
        noise: _FloatArray | None = None,
        seed: int | None = None,
        *,
        stamp_ns: int | None = None,
    ) -> ActionChunk: ...
    def publish(
        self,
        images: Mapping[str, npt.NDArray[np.uint8]],
        state: _FloatArray,
        task: str,
        noise: _FloatArray | None = None,
        seed: int | None = None,
        *,
        stamp_ns: int | None = None,
    ) -> int: ...
    def latest(self, wait_ms: int = 0) -> ActionChunk | None: ...
    @property
    def name(self) -> str: ...

class Follower:
    """One action per control tick: chunk[(now - t0)/dt], elapsed steps skipped, stale/older
    chunks refused, a linear cross-fade over ``overlap`` steps when a new chunk arrives."""

    def __init__(self, overlap: int = 0, *, max_age_ms: float | None = None) -> None: ...
    def push(self, chunk: ActionChunk, now_ns: int | None = None) -> None: ...
    def action(self, now_ns: int) -> npt.NDArray[np.float32]: ...
