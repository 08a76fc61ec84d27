"""Offline check of a bundle on episodes with the PyTorch reference: the action MSE of the policy's
chunks against the recorded actions, next to the MSE of always predicting the mean action (the
stats' mean), over every `every`-th frame. The Rust number comes from `internvla infer` (its
metrics.json); this is the trainer's own yardstick while iterating.

    python -m internvla_training.train.evaluate --bundle DIR EPISODE.mcap … [--every 10]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from .. import a15


def chunk_mse(bundle: Path, episodes: list[Path], every: int = 10, seed: int = 0) -> dict:
    from ..data import EpisodeDataset
    policy = a15.load_bundle(bundle)
    ds = EpisodeDataset.from_mcap(episodes, bundle / "embodiment.toml")
    mean = policy.action_stats["mean"].astype(np.float64)
    errs, base = [], []
    gen = torch.Generator().manual_seed(seed)
    for i in range(0, len(ds), every):
        s = ds[i]
        obs = a15.Observation(views=s["images"], state=s["state"], task=s["task"])
        noise = torch.randn((policy.config["chunk_size"], policy.config["max_action_dim"]), generator=gen)
        pred = policy.sample_actions(obs, noise, "accumulated", cache_foresight=True)["actions"].astype(np.float64)
        real = ~s["action_is_pad"]
        target = s["actions"].astype(np.float64)[real]
        errs.append(((pred[real] - target) ** 2).mean())
        base.append(((mean[None, :] - target) ** 2).mean())
    mse, mse_mean = float(np.mean(errs)), float(np.mean(base))
    return {"frames": len(errs), "mse": mse, "mean_action_mse": mse_mean, "ratio": mse / mse_mean}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("episodes", type=Path, nargs="+")
    p.add_argument("--every", type=int, default=10)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(1)
    print(json.dumps(chunk_mse(args.bundle, args.episodes, args.every)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
