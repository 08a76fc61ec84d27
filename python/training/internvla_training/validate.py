"""`python -m internvla_training validate`: the Rust module against the PyTorch reference, tap by tap.

    python -m internvla_training validate --bundle DIR [--vlm DIR] [--embodiment FILE]
        --image NAME=PATH [--image NAME=PATH …] --state v1,v2,… --task TEXT
        [--seed S | --noise FILE.npy] [--schedule accumulated|exact] [--foresight cached|recompute]
        [--budget 1e-4] [--json FILE]

Both sides get the same observation (the PNG/JPEG frames read once, as uint8 RGB), the same raw state,
task and initial noise (drawn here from --seed with `torch.randn((50, 32), generator=manual_seed(S))`,
the fixtures' rule, or read from --noise; given to the Rust module as `noise=`). The reference is
`internvla_training.a15` (float32, one thread, deterministic); the Rust side is
`internvla.Policy.taps` (the installed module, f32 weights: `precision="f32"`).

Printed per tap, in forward order: the shape and the max |Δ| — the model inputs (prompt ids, exact;
pixel values; normalized state), the vision tower (patch embed … merger = the image features), the VLM
prefix (embed, each layer's mixer and output, final norm), the prefix K/V of every full-attention layer
(Rust [P, kv_heads, head_dim]; the reference's [1, kv_heads, P, head_dim] is transposed), the foresight
tokens, each Euler step's t, time embedding, x, action tokens and velocity, and the final normalized
and post-processed actions; then the first tap over the budget. Exit status 0 when every tap is within
the budget, 1 when one is not, 2 on bad arguments or when a side refuses the observation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_OVER_BUDGET, EXIT_ERROR = 0, 1, 2


@dataclasses.dataclass
class Row:
    name: str
    shape: tuple
    diff: float  # max |Δ|, or the number of differing entries for an exact tap; inf on a shape mismatch
    budget: float
    exact: bool = False
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.diff <= self.budget

    def as_dict(self) -> dict:
        return {"name": self.name, "shape": list(self.shape), "max_abs_diff": self.diff, "budget": self.budget,
                "exact": self.exact, "ok": self.ok, "note": self.note}


def compare(name: str, got, want, budget: float, exact: bool = False) -> Row:
    if got is None:
        return Row(name, (), math.inf, budget, exact, "missing on the Rust side")
    got, want = np.asarray(got), np.asarray(want)
    if got.shape != want.shape:
        return Row(name, got.shape, math.inf, budget, exact, f"shape {list(got.shape)} vs reference {list(want.shape)}")
    if exact:
        return Row(name, got.shape, float(np.count_nonzero(got != want)), 0.0, True, "differing entries")
    if got.size == 0:
        return Row(name, got.shape, 0.0, budget)
    diff = np.abs(got.astype(np.float64) - want.astype(np.float64))
    worst = math.inf if np.isnan(diff).any() else float(diff.max())
    return Row(name, got.shape, worst, budget)


# ------------------------------------------------------------------------------------ the reference


class Hooks:
    """Forward hooks on the reference VLM: the vision tower's and the prefix stack's intermediates under
    the Rust tap names (first call wins: the reference runs the tower twice with the same input)."""

    def __init__(self, vlm):
        self.values: dict[str, np.ndarray] = {}
        self.handles = []
        visual, lm = vlm.model.visual, vlm.model.language_model
        self._out(visual.patch_embed, "vision.patch_embed")
        self._in(visual.blocks[0], "vision.embed")
        for i, block in enumerate(visual.blocks):
            self._out(block, f"vision.block.{i}")
        self._out(visual.merger.norm, "vision.merger.norm")
        self._out(visual.merger.linear_fc1, "vision.merger.fc1")
        self._out(visual.merger, "vision.merger")
        self._in(lm.layers[0], "embed")
        for i, layer in enumerate(lm.layers):
            mixer = layer.linear_attn if hasattr(layer, "linear_attn") else layer.self_attn
            self._out(mixer, f"layer.{i}.mixer")
            self._out(layer, f"layer.{i}")
        self._out(lm.norm, "norm")

    def _store(self, name: str, value) -> None:
        if name in self.values:
            return
        if isinstance(value, (tuple, list)):
            value = value[0]
        if hasattr(value, "last_hidden_state"):
            value = value.last_hidden_state
        t = value.detach().float()
        if t.dim() == 3 and t.shape[0] == 1:
            t = t[0]
        self.values[name] = t.numpy().copy()

    def _out(self, module, name: str) -> None:
        self.handles.append(module.register_forward_hook(lambda m, args, out: self._store(name, out)))

    def _in(self, module, name: str) -> None:
        def pre(m, args, kwargs):
            self._store(name, args[0] if args else kwargs["hidden_states"])
        self.handles.append(module.register_forward_pre_hook(pre, with_kwargs=True))

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def reference_taps(policy, obs, noise, schedule: str, foresight: str) -> tuple[dict, object]:
    """The reference's values under the Rust tap names, and its `Prepared`."""
    import torch

    hooks = Hooks(policy.net.vlm)
    try:
        result = policy.sample_actions(obs, noise, schedule, cache_foresight=(foresight == "cached"))
    finally:
        hooks.remove()
    taps = dict(hooks.values)
    if "vision.embed" in taps and "vision.patch_embed" in taps:
        taps["vision.pos_embed"] = taps["vision.embed"] - taps["vision.patch_embed"]
    pre, prefix = result["pre"], result["prefix"]
    taps["vision.merger"] = prefix.image_features.float().numpy()  # = the features scattered into the prompt
    for layer, (key, value) in sorted(prefix.kv.items()):
        taps[f"prefix.kv.{layer}.key"] = key[0].permute(1, 0, 2).float().numpy()
        taps[f"prefix.kv.{layer}.value"] = value[0].permute(1, 0, 2).float().numpy()
    with torch.no_grad():
        taps["suffix.foresight"] = policy.foresight().float().numpy()
        for k, step in enumerate(result["steps"]):
            taps[f"step.{k}.t"] = step["t"].reshape(1).float().numpy()
            taps[f"step.{k}.time_embedding"] = step["te"].float().numpy()
            taps[f"step.{k}.x"] = step["x"].float().numpy()
            act, _ = policy.action_tokens(step["x"][None], step["t"])
            taps[f"step.{k}.action_tokens"] = act[0].float().numpy()
            taps[f"step.{k}.velocity"] = step["velocity"].float().numpy()
    taps["actions.model"] = result["actions_model"].float().numpy()
    taps["actions.output"] = np.asarray(result["actions"], dtype=np.float32)
    return taps, pre


def tap_order(ref: dict, steps: int) -> list[str]:
    vision = [n for n in ("vision.patch_embed", "vision.pos_embed", "vision.embed") if n in ref]
    vision += sorted((n for n in ref if n.startswith("vision.block.")), key=lambda n: int(n.split(".")[2]))
    vision += [n for n in ("vision.merger.norm", "vision.merger.fc1", "vision.merger") if n in ref]
    layers = sorted({int(n.split(".")[1]) for n in ref if n.startswith("layer.")})
    prefix = ["embed"] + [f"layer.{i}{s}" for i in layers for s in (".mixer", "")] + ["norm"]
    kv = sorted((n for n in ref if n.startswith("prefix.kv.")), key=lambda n: (int(n.split(".")[2]), n))
    step_names = [f"step.{k}.{s}" for k in range(steps) for s in ("t", "time_embedding", "x", "action_tokens",
                                                                   "velocity")]
    return vision + [n for n in prefix if n in ref] + kv + ["suffix.foresight"] + step_names + [
        "actions.model", "actions.output"]


# ------------------------------------------------------------------------------------------ the CLI


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    argv = list(sys.argv[1:] if argv is None else argv)
    # `--state -0.1,0.2` would read as an option: glue the value on (`--state=-0.1,0.2`).
    for i, a in enumerate(argv[:-1]):
        if a == "--state":
            argv[i:i + 2] = [f"--state={argv[i + 1]}"]
            break
    p = argparse.ArgumentParser(prog="python -m internvla_training validate",
                                description="Rust module vs PyTorch reference, tap by tap (max |Δ| per tap).")
    p.add_argument("--bundle", required=True, type=Path, help="policy bundle directory")
    p.add_argument("--vlm", type=Path, help="VLM asset directory (default: BUNDLE/vlm)")
    p.add_argument("--embodiment", type=Path, help="embodiment.toml (default: BUNDLE/embodiment.toml)")
    p.add_argument("--image", action="append", required=True, metavar="NAME=PATH",
                   help="a camera frame (PNG/JPEG, read as RGB uint8); repeat per camera")
    p.add_argument("--state", required=True, help="raw robot state, comma-separated floats")
    p.add_argument("--task", required=True, help="the task text")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--seed", type=int, default=0, help="noise seed (torch.randn, manual_seed(S)); default 0")
    noise.add_argument("--noise", type=Path, help="initial noise, a float32 [50, 32] .npy")
    p.add_argument("--schedule", choices=("accumulated", "exact"), default="accumulated")
    p.add_argument("--foresight", choices=("cached", "recompute"), default="cached",
                   help="both sides: foresight K/V and GDN state once per observation (cached) or every step")
    p.add_argument("--budget", type=float, default=1e-4, help="max |Δ| allowed per tap (default 1e-4)")
    p.add_argument("--json", type=Path, help="also write the table as JSON to this file")
    return p.parse_args(argv)


def read_images(specs: list[str]) -> dict[str, np.ndarray]:
    from PIL import Image

    images = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--image {spec!r}: expected NAME=PATH")
        if name in images:
            raise SystemExit(f"--image {name}: given twice")
        with Image.open(path) as img:
            images[name] = np.asarray(img.convert("RGB"), dtype=np.uint8).copy()
    return images


def parse_state(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as e:
        raise SystemExit(f"--state {text!r}: {e}") from None
    if not values:
        raise SystemExit("--state: no values")
    return np.asarray(values, dtype=np.float32)


def load_reference(args):
    from internvla_training import a15

    if args.embodiment is None:
        return a15.load_bundle(args.bundle, args.vlm)
    # `load_bundle` reads BUNDLE/embodiment.toml, which may be absent when --embodiment is given: load
    # from a directory of links to the bundle's files with the given embodiment in its place.
    with tempfile.TemporaryDirectory(prefix="validate_bundle_") as tmp:
        view = Path(tmp)
        for entry in args.bundle.iterdir():
            if entry.name != "embodiment.toml":
                (view / entry.name).symlink_to(entry.resolve(), target_is_directory=entry.is_dir())
        (view / "embodiment.toml").write_text(args.embodiment.read_text())
        return a15.load_bundle(view, args.vlm)


def make_noise(args, horizon: int, width: int):
    import torch

    if args.noise is not None:
        noise = np.load(args.noise).astype(np.float32)
        if noise.shape != (horizon, width):
            raise SystemExit(f"--noise {args.noise}: shape {noise.shape}, expected ({horizon}, {width})")
        return torch.from_numpy(noise)
    return torch.randn((horizon, width), generator=torch.Generator().manual_seed(args.seed), dtype=torch.float32)


def run(args) -> tuple[list[Row], dict]:
    import torch

    import internvla
    from internvla_training.environment import configure_torch, installed_version
    from internvla_training import a15

    configure_torch()
    images, state = read_images(args.image), parse_state(args.state)
    reference = load_reference(args)
    horizon, width = reference.config["chunk_size"], reference.config["max_action_dim"]
    noise = make_noise(args, horizon, width)
    try:
        policy = internvla.Policy.load(args.bundle, vlm=args.vlm, embodiment=args.embodiment, precision="f32",
                                       schedule=args.schedule, foresight=args.foresight)
        rust = policy.taps(images, state, args.task, noise=noise.numpy())
        rust_pre = policy.prepare(images, state, args.task)
    except internvla.Error as e:
        raise SystemExit(f"the Rust module refused: {type(e).__name__}: {e}") from None
    try:
        ref, pre = reference_taps(reference, a15.Observation(views=images, state=state, task=args.task), noise,
                                  args.schedule, args.foresight)
    except ValueError as e:
        raise SystemExit(f"the reference refused: {e}") from None
    b = args.budget
    rows = [
        compare("input.prompt_ids", rust_pre["ids"], pre.input_ids[0].numpy(), b, exact=True),
        compare("input.positions", rust_pre["positions"], pre.positions[:, 0].numpy(), b, exact=True),
        compare("input.pixel_values", np.concatenate(rust_pre["pixel_values"], 0), pre.pixel_values.float().numpy(), b),
        compare("input.state_normalized", rust_pre["state"], pre.state_normalized, b),
    ]
    steps = reference.config["num_inference_steps"]
    rows += [compare(name, rust.get(name), ref[name], b) for name in tap_order(ref, steps)]
    info = {"bundle": str(args.bundle), "noise": str(args.noise) if args.noise else f"seed {args.seed}",
            "schedule": args.schedule, "foresight": args.foresight, "budget": b,
            "internvla": internvla.__version__, "torch": installed_version("torch"),
            "transformers": installed_version("transformers"), "cameras": list(images),
            "prompt_tokens": int(pre.input_ids.shape[1]), "threads": torch.get_num_threads()}
    return rows, info


def format_table(rows: list[Row], info: dict) -> str:
    lines = [f"validate {info['bundle']}: internvla {info['internvla']} vs reference (torch {info['torch']}, "
             f"transformers {info['transformers']}); noise {info['noise']}, schedule {info['schedule']}, "
             f"foresight {info['foresight']}, {info['prompt_tokens']} prompt tokens, budget {info['budget']:.0e}",
             f"{'tap':<28} {'shape':<16} {'max |Δ|':>10}  ok"]
    for r in rows:
        diff = (f"{int(r.diff)} diff" if r.exact and math.isfinite(r.diff) else f"{r.diff:.2e}")
        shape = "×".join(map(str, r.shape)) or "-"
        lines.append(f"{r.name:<28} {shape:<16} {diff:>10}  {'ok' if r.ok else 'OVER'}"
                     + (f"  ({r.note})" if r.note and not r.ok else ""))
    over = [r for r in rows if not r.ok]
    worst = max((r for r in rows if not r.exact), key=lambda r: r.diff)
    if over:
        lines.append(f"first tap over budget: {over[0].name} (max |Δ| {over[0].diff:.3e} > {over[0].budget:.0e}); "
                     f"{len(over)} of {len(rows)} taps over")
    else:
        lines.append(f"all {len(rows)} taps within {info['budget']:.0e} (worst {worst.name}: {worst.diff:.2e})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        import internvla  # noqa: F401
    except ImportError as e:
        print(f"validate: the Rust module `internvla` is not installed in this Python ({sys.executable}): {e}\n"
              "install it with: pip install ./crates/pybridge", file=sys.stderr)
        return EXIT_ERROR
    try:
        rows, info = run(args)
    except SystemExit as e:
        if isinstance(e.code, str):
            print(f"validate: {e.code}", file=sys.stderr)
            return EXIT_ERROR
        raise
    except OSError as e:  # a missing bundle, image or embodiment file on the reference side
        print(f"validate: {e}", file=sys.stderr)
        return EXIT_ERROR
    print(format_table(rows, info), flush=True)
    over = [r for r in rows if not r.ok]
    if args.json is not None:
        args.json.write_text(json.dumps({"info": info, "taps": [r.as_dict() for r in rows],
                                         "first_over_budget": over[0].name if over else None,
                                         "ok": not over}, indent=1) + "\n")
    return EXIT_OVER_BUDGET if over else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
