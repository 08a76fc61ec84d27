"""The optimisation loop shared by the stages: AdamW, linear warm-up then cosine decay, gradient
clipping at 1.0, optional bf16 autocast, resumable checkpoints, a tqdm bar, a CSV loss log and a PNG
loss curve.

Determinism: the batch of step k and the noise/time draws of step k come from generators seeded by
(seed, stage, k), so a run resumed from the checkpoint after step k takes exactly the step k + 1 an
uninterrupted run takes.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Callable

import torch
from tqdm import tqdm


@dataclasses.dataclass
class Schedule:
    steps: int
    lr: float
    warmup: int = 20
    min_lr_ratio: float = 0.1
    weight_decay: float = 0.01
    batch_size: int = 8
    clip: float = 1.0
    bf16: bool = False
    checkpoint_every: int = 50


def lr_factor(step: int, s: Schedule) -> float:
    """Linear warm-up over `warmup` steps, then cosine from 1 to `min_lr_ratio` at `steps`."""
    if step < s.warmup:
        return (step + 1) / s.warmup
    progress = (step - s.warmup) / max(1, s.steps - s.warmup)
    return s.min_lr_ratio + (1 - s.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def step_generator(seed: int, stage: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * 1_000_003 + stage * 10_007 + step)


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class CsvLog:
    """stage, step, lr, seconds and one column per loss; appended, so a resumed run continues it."""

    FIELDS = ["stage", "step", "lr", "seconds", "total", "ce", "flow", "video", "skipped"]

    def __init__(self, path: Path):
        self.path = Path(path)
        new = not self.path.exists()
        self.file = self.path.open("a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=self.FIELDS, extrasaction="ignore")
        if new:
            self.writer.writeheader()

    def write(self, row: dict) -> None:
        self.writer.writerow({k: row.get(k, "") for k in self.FIELDS})
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def run(name: str, stage: int, params: list[torch.nn.Parameter], modules: dict[str, torch.nn.Module],
        loss_fn: Callable[[int, torch.Generator], dict], schedule: Schedule, seed: int, ckpt_dir: Path,
        log: CsvLog, skipped: Callable[[], int] = lambda: 0, stop_at: int | None = None) -> list[dict]:
    """Runs `schedule.steps` optimizer steps of `loss_fn(step, generator) → {"total": …, …}` on
    `params`; resumes from `ckpt_dir/{name}.pt` when it exists. `stop_at`: return after that many
    steps (checkpointed), as an interrupted run would. Returns the logged rows of this call."""
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    ckpt = ckpt_dir / f"{name}.pt"
    opt = torch.optim.AdamW(params, lr=schedule.lr, weight_decay=schedule.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: lr_factor(k, schedule))
    start = 0
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        for key, module in modules.items():
            module.load_state_dict(state["modules"][key])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start = state["step"]
    rows = []
    bar = tqdm(range(start, schedule.steps), desc=name, initial=start, total=schedule.steps, dynamic_ncols=True)
    for step in bar:
        t0 = time.perf_counter()
        gen = step_generator(seed, stage, step)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=schedule.bf16):
            losses = loss_fn(step, gen)
        total = losses["total"]
        if not torch.isfinite(total):
            terms = {k: float(v) for k, v in losses.items()}
            raise FloatingPointError(f"{name} step {step}: the loss is not finite ({terms})")
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, schedule.clip)
        opt.step()
        sched.step()
        row = {"stage": name, "step": step + 1, "lr": opt.param_groups[0]["lr"],
               "seconds": round(time.perf_counter() - t0, 3), "skipped": skipped(),
               **{k: round(float(v.detach()), 6) for k, v in losses.items()}}
        log.write(row)
        rows.append(row)
        bar.set_postfix({k: f"{row[k]:.3f}" for k in ("total", "ce", "flow", "video") if k in row})
        done = step + 1
        if done % schedule.checkpoint_every == 0 or done == schedule.steps or done == stop_at:
            atomic_save({"modules": {k: m.state_dict() for k, m in modules.items()}, "optimizer": opt.state_dict(),
                         "scheduler": sched.state_dict(), "step": done}, ckpt)
        if done == stop_at:
            break
    bar.close()
    return rows


def loss_curve_png(csv_path: Path, png_path: Path, width: int = 900, height: int = 420) -> None:
    """Loss curves of the CSV log with Pillow (matplotlib is not installed): one line per
    (stage, loss), log-scale y, written to a temp file and renamed."""
    from PIL import Image, ImageDraw
    series: dict[str, list[float]] = {}
    with Path(csv_path).open() as f:
        for row in csv.DictReader(f):
            for key in ("ce", "flow", "video"):
                if row.get(key):
                    series.setdefault(f"{row['stage']}:{key}", []).append(max(float(row[key]), 1e-6))
    img = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(img)
    left, top, right, bottom = 60, 20, width - 200, height - 40
    draw.rectangle([left, top, right, bottom], outline="black")
    values = [v for s in series.values() for v in s]
    if values:
        lo, hi = math.log10(min(values)), math.log10(max(values))
        hi = hi if hi > lo else lo + 1
        colours = ["#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2"]
        for k, (label, ys) in enumerate(sorted(series.items())):
            colour = colours[k % len(colours)]
            pts = [(left + (right - left) * i / max(1, len(ys) - 1),
                    bottom - (bottom - top) * (math.log10(y) - lo) / (hi - lo)) for i, y in enumerate(ys)]
            if len(pts) > 1:
                draw.line(pts, fill=colour, width=2)
            draw.text((right + 10, top + 16 * k), label, fill=colour)
        for frac in (0.0, 0.5, 1.0):
            y = bottom - (bottom - top) * frac
            draw.text((5, y - 6), f"{10 ** (lo + frac * (hi - lo)):.3g}", fill="black")
        draw.text((left, bottom + 10), "step (per stage, stretched)   y: loss (log)", fill="black")
    tmp = Path(png_path).with_name(Path(png_path).name + ".tmp.png")
    img.save(tmp)
    os.replace(tmp, png_path)
