"""The eval-time input and output chain of the A1.5 policy (spec/official_model.md §5, §10), without
the network: the embodiment file, the dataset stats, normalisation, the camera frame resize and the
Qwen3-VL processor of a VLM asset folder.

- §5 / §10.3: resize-with-pad 224 (bilinear, align_corners=False, no antialias, centred zero pad,
  clamp), then `Qwen3VLProcessor` with the torchvision `Qwen2VLImageProcessor` on floats with
  do_rescale=False (bicubic, antialias, no clamp).
- State: mean/std normalisation, zero padding to 32, the 256 bins of s/3 in the prompt (original
  order, before reordering; `internvla_ref.state`), the chat prompt of `internvla_ref.prompt` with
  add_generation_prompt=True.
- Output: un-reorder, unnormalise, optional clip to stats, delta → absolute, gripper clip
  (`A15Policy.postprocess`, from the functions here).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from transformers import AutoTokenizer, Qwen2VLImageProcessor, Qwen3VLProcessor, Qwen3VLVideoProcessor

from internvla_ref.prompt import ensure_action_tokens

IMAGE_SIZE = 224
NORM_EPS = 1e-6


# --------------------------------------------------------------------------------------- embodiment

@dataclasses.dataclass
class Embodiment:
    """One robot as the bundle's `embodiment.toml` describes it (format agreed with the Rust parser)."""
    name: str
    robot: str  # key into stats.json
    control_mode: str  # the <mode> text of the prompt
    normalization: str  # mean_std | min_max | q01_q99
    cameras: list[str]  # slot order: primary, left/only wrist, right wrist
    state_features: list[str]
    state_reorder: list[int]  # model slot (of 32) of each raw state dim
    action_features: list[str]
    action_reorder: list[int]
    action_delta: list[bool]  # per raw action dim
    action_gripper: list[int]  # raw action dims clipped to [0, 1]
    clip_to_stats: bool = False

    def to_toml(self) -> str:
        def lst(values):
            return "[" + ", ".join(json.dumps(v) for v in values) + "]"
        return "\n".join([
            f"name = {json.dumps(self.name)}",
            f"robot = {json.dumps(self.robot)}",
            f"control_mode = {json.dumps(self.control_mode)}",
            f"normalization = {json.dumps(self.normalization)}",
            f"cameras = {lst(self.cameras)}",
            "",
            "[state]",
            f"features = {lst(self.state_features)}",
            f"reorder = {lst(self.state_reorder)}",
            "",
            "[action]",
            f"features = {lst(self.action_features)}",
            f"reorder = {lst(self.action_reorder)}",
            f"delta = {lst(self.action_delta)}",
            f"gripper = {lst(self.action_gripper)}",
            f"clip_to_stats = {json.dumps(self.clip_to_stats)}",
            "",
        ])

    @classmethod
    def from_toml(cls, text: str) -> "Embodiment":
        d = tomllib.loads(text)
        return cls(name=d["name"], robot=d["robot"], control_mode=d["control_mode"],
                   normalization=d.get("normalization", "mean_std"), cameras=list(d["cameras"]),
                   state_features=list(d["state"]["features"]), state_reorder=list(d["state"]["reorder"]),
                   action_features=list(d["action"]["features"]), action_reorder=list(d["action"]["reorder"]),
                   action_delta=list(d["action"]["delta"]), action_gripper=list(d["action"].get("gripper", [])),
                   clip_to_stats=bool(d["action"].get("clip_to_stats", False)))

    @property
    def state_dim(self) -> int:
        return len(self.state_reorder)

    @property
    def action_dim(self) -> int:
        return len(self.action_reorder)


@dataclasses.dataclass
class Observation:
    """One control step's input: raw camera frames, the raw state and the task text."""
    views: dict[str, np.ndarray]  # camera name → HWC uint8
    state: np.ndarray  # raw state, [D_raw]
    task: str


# -------------------------------------------------------------------------------------------- stats

def feature_stats(stats: dict, robot: str, features: list[str]) -> dict[str, np.ndarray]:
    """Concatenates the stats of `features` (schema order) for one robot, as float32 arrays."""
    if robot not in stats:
        raise KeyError(f"stats.json has no robot {robot!r}; it has {sorted(stats)}")
    per_robot = stats[robot]
    missing = [f for f in features if f not in per_robot]
    if missing:
        raise KeyError(f"stats[{robot!r}] lacks {missing}; it has {sorted(per_robot)}")
    keys = ("mean", "std", "min", "max", "q01", "q99")
    return {k: np.concatenate([np.asarray(per_robot[f][k], dtype=np.float32) for f in features]) for k in keys}


def normalize(x: np.ndarray, st: dict, mode: str) -> np.ndarray:
    """mean_std (TC 250-386): (x - mean) / (std + 1e-6), float32."""
    if mode != "mean_std":
        raise NotImplementedError(f"normalization {mode!r}: only mean_std (the official default) is referenced")
    return (x.astype(np.float32) - st["mean"]) / (st["std"] + np.float32(NORM_EPS))


def unnormalize(x: np.ndarray, st: dict, mode: str) -> np.ndarray:
    """mean_std inverse: x · (std + 1e-6) + mean, in the dtype of x (float32 for the goldens)."""
    if mode != "mean_std":
        raise NotImplementedError(f"normalization {mode!r}: only mean_std (the official default) is referenced")
    dt = x.dtype.type
    return x * (st["std"].astype(x.dtype) + dt(NORM_EPS)) + st["mean"].astype(x.dtype)


# ------------------------------------------------------------------------------------------- images

def bilinear(img: torch.Tensor, size: tuple[int, int], threads: int = 2) -> torch.Tensor:
    """F.interpolate(bilinear, align_corners=False, no antialias) on CHW float.

    ATen picks its kernel by thread count: with one thread and 3 channels it runs the channels-last
    vectorised kernel, otherwise the generic one. They differ by a few 1e-6 (measured and stored in
    tests/fixtures/vision/preprocess.json). Deployments run multi-threaded, so the goldens use the
    generic kernel (threads=2)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return F.interpolate(img[None], size=size, mode="bilinear", align_corners=False, antialias=False)[0]
    finally:
        torch.set_num_threads(before)


def resize_with_pad(img: torch.Tensor, height: int = IMAGE_SIZE, width: int = IMAGE_SIZE,
                    threads: int = 2) -> torch.Tensor:
    """§5 step 1 / §10.3: s = min(height/H, width/W), round(H·s) × round(W·s) (Python round: half to
    even), bilinear, centred zero pad (top = ⌊Δh/2⌋, left = ⌊Δw/2⌋), clamp to [0, 1]. CHW float in,
    CHW float out."""
    _, h, w = img.shape
    s = min(height / h, width / w)
    nh, nw = max(1, int(round(h * s))), max(1, int(round(w * s)))
    # Same size: bilinear with align_corners=False samples exactly the source pixels (weights 1, 0),
    # so the copy is the same result without the interpolation pass.
    resized = img if (nh, nw) == (h, w) else bilinear(img, (nh, nw), threads)
    out = torch.zeros((img.shape[0], height, width), dtype=torch.float32)
    top, left = (height - nh) // 2, (width - nw) // 2
    out[:, top:top + nh, left:left + nw] = resized
    return out.clamp(0.0, 1.0)


def u8_to_float(image: np.ndarray) -> torch.Tensor:
    """HWC uint8 camera frame → CHW float32 in [0, 1] (x / 255)."""
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3, (image.dtype, image.shape)
    return torch.from_numpy(np.array(image, copy=True)).permute(2, 0, 1).to(torch.float32) / 255.0


# ---------------------------------------------------------------------------------------- processor

def load_processor(vlm_dir: Path) -> tuple[Qwen3VLProcessor, int]:
    """The Qwen3-VL processor from a VLM asset folder: tokenizer.json (+ tokenizer_config.json,
    chat_template.jinja) and the torchvision image processor from preprocessor_config.json."""
    tokenizer = AutoTokenizer.from_pretrained(str(vlm_dir))
    template = (vlm_dir / "chat_template.jinja").read_text()
    action_min = ensure_action_tokens(tokenizer)
    pre = json.loads((vlm_dir / "preprocessor_config.json").read_text())
    keys = ("size", "patch_size", "temporal_patch_size", "merge_size", "image_mean", "image_std")
    image_processor = Qwen2VLImageProcessor(**{k: pre[k] for k in keys})
    video_processor = Qwen3VLVideoProcessor(**{k: pre[k] for k in ("patch_size", "temporal_patch_size", "merge_size")})
    processor = Qwen3VLProcessor(image_processor=image_processor, tokenizer=tokenizer,
                                 video_processor=video_processor, chat_template=template)
    return processor, action_min

