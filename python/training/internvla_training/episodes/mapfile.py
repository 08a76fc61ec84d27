"""The embodiment TOML's `[mcap]` map (the topic → model-input map that `internvla infer` reads),
rendered from Python values and appended to a bundle's embodiment.toml."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def mcap_map(*, cameras: dict[str, str], state: dict, instruction: dict, action: dict | None = None,
             rate_hz: float = 10, time: str = "header", max_skew_ms: float = 50) -> str:
    """The `[mcap]` section. `cameras`: embodiment camera name → topic; `state`/`action`: {topic,
    field, names?}; `instruction`: {topic = …} | {metadata = …} | {text = …}."""
    lines = ["[mcap]", f"rate_hz = {_value(rate_hz)}", f"time = {_value(time)}", f"max_skew_ms = {_value(max_skew_ms)}",
             f"instruction = {_value(instruction)}", "", "[mcap.cameras]"]
    lines += [f"{name} = {_value(topic)}" for name, topic in cameras.items()]
    for section, spec in (("state", state), ("action", action)):
        if spec is not None:
            lines += ["", f"[mcap.{section}]"] + [f"{k} = {_value(v)}" for k, v in spec.items()]
    text = "\n".join(lines) + "\n"
    tomllib.loads(text)  # must parse
    return text


def embodiment_with_map(base: str | Path, **map_args) -> str:
    """A bundle's embodiment.toml text (a path or the text) followed by the `[mcap]` map."""
    text = Path(base).read_text() if isinstance(base, Path) or "\n" not in str(base) else str(base)
    if "[mcap" in text:
        raise ValueError("the base embodiment already has an [mcap] map")
    full = text.rstrip("\n") + "\n\n" + mcap_map(**map_args)
    tomllib.loads(full)
    return full
