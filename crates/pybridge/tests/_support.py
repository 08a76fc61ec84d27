"""Shared helpers of the pybridge suite: fixture paths, a minimal safetensors reader and the golden
observation of each committed policy bundle. Only numpy and the installed `internvla` are used."""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
FIXTURES = REPO / "tests" / "fixtures"
POLICY_FIXTURES = FIXTURES / "policy"
POLICY_CASES = ("tiny_a15_f32", "tiny_a15_bf16")

_DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32, "U8": np.uint8,
           "BF16": np.uint16, "F16": np.float16}


def read_safetensors(path: Path) -> dict[str, np.ndarray]:
    """Every tensor of a safetensors file: u64 header length, JSON header, raw little-endian bytes.
    BF16 tensors come back as their raw uint16 bit patterns."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    body = memoryview(raw)[8 + n:]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        start, end = info["data_offsets"]
        dtype = np.dtype(_DTYPES[info["dtype"]]).newbyteorder("<")
        out[name] = np.frombuffer(body[start:end], dtype=dtype).reshape(info["shape"])
    return out


@dataclasses.dataclass
class Golden:
    """One committed policy bundle with its golden observation and answers."""
    name: str
    bundle: Path
    meta: dict
    tensors: dict[str, np.ndarray]

    @classmethod
    def open(cls, name: str) -> "Golden":
        bundle = POLICY_FIXTURES / name
        meta = json.loads((bundle / "golden.json").read_text())
        return cls(name, bundle, meta, read_safetensors(bundle / "golden.safetensors"))

    @property
    def images(self) -> dict[str, np.ndarray]:
        return {cam: self.tensors[f"input.view.{i}"] for i, cam in enumerate(self.meta["cameras"])}

    @property
    def state(self) -> np.ndarray:
        return self.tensors["input.state"]

    @property
    def noise(self) -> np.ndarray:
        return self.tensors["input.noise"]

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def schedule(self) -> str:
        return self.meta["options"]["schedule"]

    def observation(self) -> tuple[dict[str, np.ndarray], np.ndarray, str]:
        return self.images, self.state, self.task

    def vlm_config(self) -> dict:
        return json.loads((self.bundle / "vlm" / "config.json").read_text())

    def layer_types(self) -> list[str]:
        return self.vlm_config()["text_config"]["layer_types"]


def max_abs(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, f"shapes differ: {a.shape} vs {b.shape}"
    return float(np.abs(a - b).max()) if a.size else 0.0
