"""The eval's `summary.json` and `summary.png`.

summary.json:
    bundle, bundle_hash, embodiment, embodiment_sha256, seed, every, runner {ray, workers, cpus_per_worker, hosts},
    episodes {EPISODE: {out, metrics_path, plot_path, resumed, attempts, timing, metrics}}  (those done),
    errors {EPISODE or ARGUMENT: {type, message, attempts}}                                 (those not),
    aggregate {episodes, failed, resumed, observations, chunks, mse, mae, mse_mean_predictor,
               first_action_mse, gripper_agreement, nan_count, clip_count},
    timing {wall_s, startup_s, run_s, episodes_run, episodes_per_hour, replay_s, model_s, other_s, load_s}
EPISODE is the episode's absolute path (what its outputs record). The error metrics of `aggregate` are
weighted by each episode's observation count (as in `internvla infer DIR`'s batch metrics), over the
episodes that have them. `timing` is measured wall time (this run's episodes only; resumed ones are
not counted): startup_s is the time to the workers being ready (Ray's start, the policy loads),
run_s the rest, episodes_per_hour = episodes_run / run_s; replay_s sums the replay calls, model_s
the chunks' `timings_ms.total` in the outputs, other_s the rest (the bundle opened per call, episode
decode and alignment, output writing, metrics, plot).

summary.png: per episode, the MSE of its executed actions next to the MSE of always predicting its
mean recorded action (drawn with Pillow).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

WEIGHTED = ("mse", "mae", "mse_mean_predictor", "first_action_mse", "gripper_agreement")
SUMMED = ("chunks", "nan_count", "clip_count")


def aggregate(episodes: dict[str, dict], errors: dict[str, dict]) -> dict:
    metrics = [e["metrics"] for e in episodes.values()]
    out: dict = {"episodes": len(episodes), "failed": len(errors),
                 "resumed": sum(1 for e in episodes.values() if e.get("resumed")),
                 "observations": sum(int(m.get("observations", 0)) for m in metrics)}
    for key in WEIGHTED:
        pairs = [(m[key], m.get("observations", 0)) for m in metrics if m.get(key) is not None]
        weight = sum(w for _, w in pairs)
        out[key] = sum(v * w for v, w in pairs) / weight if weight > 0 else None
    for key in SUMMED:
        out[key] = sum(int(m.get(key) or 0) for m in metrics)
    return out


def timing(episodes: dict[str, dict], wall_s: float, startup_s: float, load_s: float) -> dict:
    ran = [e["timing"] for e in episodes.values() if not e.get("resumed") and e.get("timing")]

    def total(key):
        values = [t[key] for t in ran if t.get(key) is not None]
        return sum(values) if values else None

    run_s = wall_s - startup_s
    return {"wall_s": wall_s, "startup_s": startup_s, "run_s": run_s, "episodes_run": len(ran),
            "episodes_per_hour": len(ran) * 3600.0 / run_s if ran and run_s > 0 else None,
            "replay_s": total("replay_s"), "model_s": total("model_s"), "other_s": total("other_s"),
            "load_s": load_s}


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json(path: Path, summary: dict) -> None:
    write_atomic(path, (json.dumps(summary, indent=2) + "\n").encode())


def plot(path: Path, summary: dict) -> None:
    """A bar chart: per episode (numbered as in summary.json's order), its MSE (blue) and the
    mean-predictor MSE (grey); failed episodes are listed below, not drawn."""
    import io

    from PIL import Image, ImageDraw, ImageFont

    rows = [(Path(ep).name, e["metrics"].get("mse"), e["metrics"].get("mse_mean_predictor"))
            for ep, e in summary["episodes"].items()]
    n = max(len(rows), 1)
    font = ImageFont.load_default()
    left, right, top, bottom = 70, 20, 50, 70
    group = max(4, min(60, 1600 // n))
    width = max(480, left + right + group * n)
    height = 360
    img = Image.new("RGB", (width, height), "white")
    d = ImageDraw.Draw(img)
    values = [v for _, a, b in rows for v in (a, b) if v is not None]
    vmax = max(values) if values else 1.0
    vmax = vmax if vmax > 0 else 1.0
    plot_h = height - top - bottom
    agg = summary["aggregate"]
    title = f"{agg['episodes']} episodes, {agg['failed']} failed"
    if agg.get("mse") is not None:
        title += f"; weighted MSE {agg['mse']:.4g}"
    d.text((left, 10), title, fill="black", font=font)
    d.rectangle([left + 4, 28, left + 14, 38], fill=(52, 101, 164))
    d.text((left + 18, 27), "MSE", fill="black", font=font)
    d.rectangle([left + 64, 28, left + 74, 38], fill=(160, 160, 160))
    d.text((left + 78, 27), "mean-predictor MSE", fill="black", font=font)
    d.line([left, top, left, top + plot_h, width - right, top + plot_h], fill="black")
    for frac in (0.0, 0.5, 1.0):
        y = top + plot_h - frac * plot_h
        d.line([left - 4, y, left, y], fill="black")
        d.text((4, y - 6), f"{frac * vmax:.3g}", fill="black", font=font)
    bar = max(1, (group - 2) // 2)
    for k, (name, mse, base) in enumerate(rows):
        x = left + k * group + 1
        for j, (v, colour) in enumerate(((mse, (52, 101, 164)), (base, (160, 160, 160)))):
            if v is None:
                continue
            h = v / vmax * plot_h
            d.rectangle([x + j * bar, top + plot_h - h, x + (j + 1) * bar - 1, top + plot_h], fill=colour)
        if group >= 14:
            d.text((x, top + plot_h + 4), str(k), fill="black", font=font)
    if summary["errors"]:
        d.text((left, height - 36), f"failed: {', '.join(Path(e).name for e in summary['errors'])}"[:200],
               fill=(180, 0, 0), font=font)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    write_atomic(path, buf.getvalue())
