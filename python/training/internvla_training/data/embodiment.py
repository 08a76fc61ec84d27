"""The parts of an embodiment.toml (crates/runtime/src/embodiment/mod.rs) that training reads: the
stats key and features, the camera order (= view slots), the state/action widths and the `[mcap]`
map. Checked like the runtime checks them, with errors that name the file and the key."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path


class EmbodimentError(ValueError):
    pass


@dataclass(frozen=True)
class TrainingEmbodiment:
    origin: str
    name: str
    robot: str
    control_mode: str
    normalization: str
    cameras: tuple[str, ...]
    state_features: tuple[str, ...]
    action_features: tuple[str, ...]
    state_dim: int | None
    action_dim: int | None
    delta: tuple[bool, ...] | None
    mcap: dict

    @staticmethod
    def load(path: str | Path) -> "TrainingEmbodiment":
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise EmbodimentError(f"embodiment {path}: {e}") from e
        return TrainingEmbodiment.from_dict(raw, str(path))

    @staticmethod
    def from_dict(raw: dict, origin: str) -> "TrainingEmbodiment":
        def bad(msg: str) -> EmbodimentError:
            return EmbodimentError(f"embodiment {origin}: {msg}")

        for key in ("name", "robot", "cameras", "state", "action"):
            if key not in raw:
                raise bad(f"lacks `{key}`")
        mcap = raw.get("mcap")
        if mcap is None:
            raise bad("has no [mcap] map (topics → cameras, state, action, instruction); training reads episodes "
                      "through it")
        for key in ("rate_hz", "cameras", "state", "instruction"):
            if key not in mcap:
                raise bad(f"[mcap] lacks `{key}`")
        if not float(mcap["rate_hz"]) > 0:
            raise bad(f"mcap.rate_hz must be positive, got {mcap['rate_hz']}")
        if sum(k in mcap["instruction"] for k in ("topic", "metadata", "text")) != 1:
            raise bad("mcap.instruction needs exactly one of topic, metadata or text")
        cameras = tuple(raw["cameras"])
        for cam in mcap["cameras"]:
            if cam not in cameras:
                raise bad(f'mcap.cameras.{cam}: the embodiment has no camera "{cam}" (it has: {", ".join(cameras)})')
        if mcap.get("time", "header") not in ("header", "log"):
            raise bad(f"mcap.time must be \"header\" or \"log\", got {mcap['time']!r}")

        def width(side: str) -> int | None:
            spec = raw[side]
            dims = [("dim", spec.get("dim")), ("reorder", len(spec["reorder"]) if "reorder" in spec else None)]
            if side == "action" and "delta" in spec:
                dims.append(("delta", len(spec["delta"])))
            src = mcap.get(side)
            if src is not None and src.get("names") is not None:
                dims.append((f"mcap.{side}.names", len(src["names"])))
            known = [(k, v) for k, v in dims if v is not None]
            if len({v for _, v in known}) > 1:
                raise bad(f"{side} widths disagree: " + ", ".join(f"{k} gives {v}" for k, v in known))
            return known[0][1] if known else None

        action = raw["action"]
        return TrainingEmbodiment(
            origin=origin, name=raw["name"], robot=raw["robot"], control_mode=raw.get("control_mode", "joint"),
            normalization=raw.get("normalization", "mean_std"), cameras=cameras,
            state_features=tuple(raw["state"]["features"]), action_features=tuple(action["features"]),
            state_dim=width("state"), action_dim=width("action"),
            delta=tuple(action["delta"]) if "delta" in action else None, mcap=mcap)
