"""`python -m internvla_training train`: the stages end to end on episodes or synthetic samples.

    python -m internvla_training train --out BUNDLE [--episodes EP.mcap … --embodiment FILE.toml |
        --synthetic N] [--work DIR] [--seed S] [--stage0-steps N] [--stage1-steps N] [--stage2-steps N]
        [--batch B] [--lr LR] [--bf16] [--wan DIR] [--threads T]

Writes the bundle in the official layout to --out, and losses.csv, losses.png, skipped.json and
checkpoints/ (resumed when present) to --work (default: OUT.work). Prints the skipped-sample counts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from .. import a15
from . import synthetic
from .trainer import Trainer, TrainSettings


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m internvla_training train", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="bundle directory to write")
    p.add_argument("--work", type=Path, help="logs and checkpoints (default OUT.work)")
    p.add_argument("--episodes", type=Path, nargs="*", default=[], help="ROS 2 MCAP episodes")
    p.add_argument("--embodiment", type=Path, help="embodiment.toml with the [mcap] map (with --episodes)")
    p.add_argument("--synthetic", type=int, default=0, help="train on N in-memory synthetic samples instead")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stage0-steps", type=int, default=100)
    p.add_argument("--stage1-steps", type=int, default=100)
    p.add_argument("--stage2-steps", type=int, default=300)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--bf16", action="store_true", help="bf16 autocast (CPUs with AMX/AVX512-BF16)")
    p.add_argument("--wan", type=Path, help="a diffusers Wan directory (transformer/, vae/); skips stage 0")
    p.add_argument("--threads", type=int, default=2)
    return p.parse_args(argv)


def load_dataset(args):
    if args.synthetic:
        return synthetic.samples(args.synthetic, args.seed), synthetic.embodiment(), None
    if not args.episodes or not args.embodiment:
        raise SystemExit("give --episodes and --embodiment, or --synthetic N")
    from ..data import EpisodeDataset  # the simulator branch's MCAP reader
    text = args.embodiment.read_text()
    dataset = EpisodeDataset.from_mcap([str(p) for p in args.episodes], str(args.embodiment))
    mcap = text[text.index("[mcap]"):] if "[mcap]" in text else None
    if "reorder" in text:
        embodiment = a15.Embodiment.from_toml(text)
    else:  # the `dim = N` form (identity reorder), as sim-episodes writes it
        from .demo import demo_embodiment
        embodiment = demo_embodiment(text, delta=False)
    return dataset, embodiment, mcap


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(args.threads)
    dataset, embodiment, mcap = load_dataset(args)
    s = TrainSettings(seed=args.seed, wan_dir=args.wan)
    for sched, steps in ((s.stage0, args.stage0_steps), (s.stage1, args.stage1_steps), (s.stage2, args.stage2_steps)):
        sched.steps, sched.batch_size, sched.bf16 = steps, args.batch, args.bf16
    s.stage1.lr = s.stage2.lr = args.lr
    work = args.work or args.out.with_name(args.out.name + ".work")
    trainer = Trainer(dataset, embodiment, work, s)
    times = trainer.run_all()
    trainer.export(args.out, mcap)
    print(json.dumps({"bundle": str(args.out), "work": str(work), "skipped": dict(trainer.skips.counts),
                      **{k: round(v, 1) for k, v in times.items()}}))
    return 0


