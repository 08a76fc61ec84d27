"""Closed loop: a bundle's policy, run by the Rust runtime through the `internvla` module, drives
the planar-arm simulator (internvla_training.sim) the way a robot would run it.

Each trial resets the simulator with its own seeded scene and start pose, then repeats: infer a
chunk from the current cameras, state and instruction; execute its first `executed_horizon`
commanded joint positions one control period each (the simulator clamps them to the URDF limits
and rate-limits them by the URDF velocities); re-plan. A trial succeeds when the tool has stayed
within `SUCCESS_RADIUS` of the named block's centre for `DWELL_STEPS` consecutive periods (the arm
reached the block and stopped there: sweeping across it does not count, so a policy that flails
at random scores near zero), and fails after `max_steps` periods.

Trials are seeded (`seed`, trial index) from a stream of their own, so their scenes are never the
training or held-out demo episodes'. A fixed fraction (`heldout_fraction`, evenly spread) asks for
a held-out colour–place binding (sim.scene.HELDOUT_BINDINGS); their success is reported apart.

    python -m internvla_training closed-loop --bundle DIR --trials 50 --seed 0 --json
        [--strip OUT.png] [--video OUT.gif | OUT.mp4] [--executed-horizon N] [--max-steps N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from .sim import PlanarArmSim
from .sim.episodes import embodiment_toml
from .sim.scene import SUCCESS_RADIUS

MAX_STEPS = 60
DWELL_STEPS = 3
HELDOUT_FRACTION = 0.2
TRIAL_STREAM = 7  # SeedSequence tag of closed-loop scenes (training episodes use 0, held-out demos 1)


class ExpertPolicy:
    """The scripted expert behind the policy interface (`infer` → an object with `actions`): the
    closed loop's upper bound, and a check of the chunk executor itself."""

    def __init__(self, sim: PlanarArmSim, horizon: int = 50):
        self.sim, self.horizon = sim, horizon
        self.state_dim = self.action_dim = sim.arm.dof
        self.cameras = ["top", "wrist"]

    def infer(self, images, state, task, seed=None):
        class Chunk:
            actions = self.sim.expert_chunk(self.horizon)
        return Chunk()


def trial_seed(seed: int, trial: int) -> int:
    return int(np.random.SeedSequence([seed, TRIAL_STREAM, trial]).generate_state(1)[0])


def is_heldout_trial(trial: int, fraction: float) -> bool:
    """Evenly spread: floor(trials · fraction) of the first `trials` trials are held out."""
    return math.floor((trial + 1) * fraction) > math.floor(trial * fraction)


def executed_horizon_of(bundle: Path, horizon: int) -> int:
    """The bundle's `n_action_steps` (what the official policy executes before re-planning)."""
    try:
        steps = int(json.loads((bundle / "config.json").read_text()).get("n_action_steps", horizon))
    except (OSError, ValueError) as e:
        raise ValueError(f"bundle {bundle}: cannot read n_action_steps from config.json: {e}") from e
    return max(1, min(steps, horizon))


def run_trial(policy, sim: PlanarArmSim, seed: int, heldout: bool, executed_horizon: int, max_steps: int,
              record: bool = False, dwell_steps: int = DWELL_STEPS) -> dict:
    obs = sim.reset(seed, split="heldout" if heldout else "train")
    target = sim.scene.target_block
    frames = [(obs.images, 0)] if record else []
    steps, inferences, infer_s, min_distance = 0, 0, 0.0, sim.target_distance()
    dwell, success = 0, False
    while not success and steps < max_steps:
        clock = time.perf_counter()
        chunk = policy.infer(obs.images, obs.state.astype(np.float32), obs.task, seed=(seed + inferences) % 2**63)
        infer_s += time.perf_counter() - clock
        inferences += 1
        for command in np.asarray(chunk.actions)[:executed_horizon]:
            obs = sim.step(command)
            steps += 1
            min_distance = min(min_distance, sim.target_distance())
            dwell = dwell + 1 if sim.success else 0
            if record:
                frames.append((obs.images, steps))
            if dwell >= dwell_steps or steps >= max_steps:
                success = dwell >= dwell_steps
                break
    return {"seed": seed, "heldout_binding": heldout, "task": sim.scene.instruction,
            "target": {"colour": target.colour, "column": target.column, "row": target.row},
            "success": bool(success), "steps": steps, "final_distance": round(sim.target_distance(), 4),
            "min_distance": round(min_distance, 4), "inferences": inferences,
            "mean_infer_ms": round(1e3 * infer_s / max(inferences, 1), 2), "_frames": frames}


def run(bundle, trials: int = 50, seed: int = 0, video=None, *, strip=None, embodiment=None,
        executed_horizon: int | None = None, max_steps: int = MAX_STEPS, heldout_fraction: float = HELDOUT_FRACTION,
        record_trial: int = 0, policy=None) -> dict:
    """Runs `trials` closed-loop trials; returns the summary dict (see `main`). `video` (.gif, or
    .mp4 with imageio-ffmpeg installed) and `strip` (.png) show trial `record_trial`."""
    bundle = Path(bundle) if bundle is not None else None
    if trials < 1:
        raise ValueError(f"trials = {trials}: at least one trial is needed")
    if not 0.0 <= heldout_fraction <= 1.0:
        raise ValueError(f"heldout_fraction = {heldout_fraction} is not in [0, 1]")
    sim = PlanarArmSim()
    if policy == "expert":
        policy = ExpertPolicy(sim)
    elif policy is None:
        if bundle is None:
            raise ValueError("give a bundle (or policy='expert')")
        import internvla

        policy = internvla.Policy.load(bundle, embodiment=embodiment)
    if policy.state_dim != sim.arm.dof or policy.action_dim != sim.arm.dof:
        raise ValueError(f"bundle {bundle}: the policy's state/action widths are {policy.state_dim}/"
                         f"{policy.action_dim}; the planar arm has {sim.arm.dof} joints ({sim.arm.joint_names})")
    missing = [c for c in ("top", "wrist") if c not in policy.cameras]
    if missing:
        raise ValueError(f"bundle {bundle}: its embodiment has cameras {policy.cameras}, lacking {missing} "
                         f"(the planar arm's embodiment:\n{embodiment_toml()})")
    if executed_horizon is None and bundle is None:
        raise ValueError("executed_horizon is needed without a bundle (it is the bundle's n_action_steps)")
    horizon = executed_horizon or executed_horizon_of(bundle, policy.horizon)
    results, recorded = [], None
    clock = time.perf_counter()
    for trial in range(trials):
        r = run_trial(policy, sim, trial_seed(seed, trial), is_heldout_trial(trial, heldout_fraction), horizon,
                      max_steps, record=(trial == record_trial and (video is not None or strip is not None)))
        r["trial"] = trial
        if r["_frames"]:
            recorded = (r.pop("_frames"), r)
        r.pop("_frames", None)
        results.append(r)
    wall = time.perf_counter() - clock

    def rate(rs):
        return round(sum(r["success"] for r in rs) / len(rs), 4) if rs else None

    heldout = [r for r in results if r["heldout_binding"]]
    seen = [r for r in results if not r["heldout_binding"]]
    wins = [r["steps"] for r in results if r["success"]]
    summary = {
        "bundle": str(bundle) if bundle is not None else None,
        "policy": "internvla" if bundle is not None and not isinstance(policy, ExpertPolicy) else type(policy).__name__,
        "trials": trials, "seed": seed,
        "success_rate": rate(results),
        "heldout_binding_success_rate": rate(heldout), "heldout_binding_trials": len(heldout),
        "train_binding_success_rate": rate(seen), "train_binding_trials": len(seen),
        "mean_steps_to_success": round(float(np.mean(wins)), 2) if wins else None,
        "executed_horizon": horizon, "max_steps": max_steps, "success_radius_m": SUCCESS_RADIUS, "dwell_steps": DWELL_STEPS,
        "rate_hz": sim.rate_hz, "mean_infer_ms": round(float(np.mean([r["mean_infer_ms"] for r in results])), 2),
        "wall_s": round(wall, 2), "per_trial": results,
    }
    if recorded is not None:
        frames, r = recorded
        if strip is not None:
            summary["strip"] = str(write_strip(frames, r, strip))
        if video is not None:
            summary["video"] = str(write_video(frames, video, sim.rate_hz))
    return summary


def _panel(images: dict, caption: str):
    from PIL import Image, ImageDraw
    panel = Image.fromarray(np.concatenate([images["top"], images["wrist"]], axis=0))
    ImageDraw.Draw(panel).text((4, 4), caption, fill=(255, 255, 255))
    return panel


def write_strip(frames, result: dict, path, columns: int = 8) -> Path:
    """A PNG strip: up to `columns` evenly spaced steps of the trial (top camera over wrist)."""
    from PIL import Image, ImageDraw
    path = Path(path)
    picks = sorted({round(i) for i in np.linspace(0, len(frames) - 1, min(columns, len(frames)))})
    panels = [_panel(frames[i][0], f"t={frames[i][1]}") for i in picks]
    title = 18
    strip = Image.new("RGB", (sum(p.width for p in panels), panels[0].height + title), (0, 0, 0))
    for k, p in enumerate(panels):
        strip.paste(p, (k * p.width, title))
    verdict = f"success in {result['steps']} steps" if result["success"] else f"failed after {result['steps']} steps"
    ImageDraw.Draw(strip).text((4, 3), f"{result['task']} ({'held-out binding, ' if result['heldout_binding'] else ''}"
                                       f"{verdict})", fill=(255, 255, 255))
    tmp = path.with_name(f".{path.name}.tmp")
    strip.save(tmp, format="PNG")
    tmp.replace(path)
    return path


def write_video(frames, path, rate_hz: float) -> Path:
    """An animated GIF (Pillow) or, when imageio-ffmpeg is installed, an MP4."""
    path = Path(path)
    panels = [_panel(images, f"t={step}") for images, step in frames]
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    if path.suffix.lower() == ".gif":
        panels[0].save(tmp, format="GIF", save_all=True, append_images=panels[1:], duration=round(1000 / rate_hz),
                       loop=0)
    elif path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError as e:
            raise ValueError(f"--video {path}: MP4 needs imageio-ffmpeg, which is not installed; write a .gif or "
                             f"use --strip OUT.png") from e
        writer = imageio_ffmpeg.write_frames(str(tmp), panels[0].size, fps=rate_hz, macro_block_size=1)
        writer.send(None)
        for p in panels:
            writer.send(np.ascontiguousarray(np.asarray(p)))
        writer.close()
    else:
        raise ValueError(f"--video {path}: the suffix must be .gif or .mp4")
    tmp.replace(path)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m internvla_training closed-loop",
                                 description=__doc__.split("\n\n")[0].replace("\n", " "))
    source = ap.add_mutually_exclusive_group(required=True)
    source.add_argument("--bundle", type=Path, help="the policy bundle, run by the Rust runtime (internvla)")
    source.add_argument("--expert", action="store_true",
                        help="the scripted expert instead of a policy (the upper bound; needs --executed-horizon)")
    ap.add_argument("--embodiment", type=Path, help="overrides the bundle's embodiment.toml")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--executed-horizon", type=int, help="actions executed per chunk (default: n_action_steps)")
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS, help="control periods before a trial fails")
    ap.add_argument("--heldout-fraction", type=float, default=HELDOUT_FRACTION)
    ap.add_argument("--json", action="store_true", help="print the summary as JSON (per-trial results included)")
    ap.add_argument("--strip", type=Path, help="PNG strip of trial --record-trial")
    ap.add_argument("--video", type=Path, help="GIF (or MP4 with imageio-ffmpeg) of trial --record-trial")
    ap.add_argument("--record-trial", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        summary = run(args.bundle, args.trials, args.seed, args.video, strip=args.strip, embodiment=args.embodiment,
                      executed_horizon=args.executed_horizon, max_steps=args.max_steps,
                      heldout_fraction=args.heldout_fraction, record_trial=args.record_trial,
                      policy="expert" if args.expert else None)
    except (ValueError, OSError) as e:
        print(f"closed-loop: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"success {summary['success_rate']:.0%} of {summary['trials']} trials "
              f"(held-out binding {summary['heldout_binding_success_rate']} of {summary['heldout_binding_trials']}), "
              f"mean steps to success {summary['mean_steps_to_success']}, {summary['wall_s']} s")
    return 0
