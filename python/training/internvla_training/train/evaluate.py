"""Offline check of a bundle on episodes with the PyTorch reference: the action MSE of the policy's
chunks against the recorded actions, next to the MSE of always predicting the mean action (the
stats' mean), over every `every`-th frame. The Rust number comes from `internvla infer` (its
metrics.json); this is the trainer's own yardstick while iterating.

    python -m internvla_training.train.evaluate --bundle DIR EPISODE.mcap … [--every 10] [--closed-loop N]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from .. import a15


def chunk_mse(bundle: Path, episodes: list[Path], every: int | None = None, seed: int = 0) -> dict:
    """Per episode, the rule of the runtime's metrics.rs: a chunk every `every` observations (default
    n_action_steps), its first `every` actions paired with the recorded ones; the baseline predicts
    the mean of those recorded actions (per episode)."""
    from ..data import EpisodeDataset
    policy = a15.load_bundle(bundle)
    every = every or policy.config["n_action_steps"]
    gen = torch.Generator().manual_seed(seed)
    out = []
    for path in episodes:
        ds = EpisodeDataset.from_mcap([path], bundle / "embodiment.toml")
        pred_all, rec_all = [], []
        for i in range(0, len(ds), every):
            s = ds[i]
            obs = a15.Observation(views=s["images"], state=s["state"], task=s["task"])
            noise = torch.randn((policy.config["chunk_size"], policy.config["max_action_dim"]), generator=gen)
            pred = policy.sample_actions(obs, noise, "accumulated", cache_foresight=True)["actions"]
            real = ~s["action_is_pad"][:every]
            pred_all.append(pred[:every][real].astype(np.float64))
            rec_all.append(s["actions"][:every][real].astype(np.float64))
        pred, rec = np.concatenate(pred_all), np.concatenate(rec_all)
        mse = float(((pred - rec) ** 2).mean())
        base = float(((rec - rec.mean(0)) ** 2).mean())
        out.append({"episode": str(path), "pairs": int(len(rec)), "mse": mse, "mse_mean_predictor": base,
                    "ratio": mse / base})
    return {"episodes": out, "mean_ratio": float(np.mean([e["ratio"] for e in out]))}


class TorchPolicy:
    """The PyTorch reference behind closed_loop's policy interface (`infer` → `.actions`), for
    iterating before the Rust module is built; noise from `seed` as the fixtures draw it."""

    def __init__(self, bundle: Path):
        self.policy = a15.load_bundle(bundle)
        emb = self.policy.embodiment
        self.state_dim, self.action_dim, self.cameras = emb.state_dim, emb.action_dim, list(emb.cameras)
        self.horizon = self.policy.config["chunk_size"]

    def infer(self, images, state, task, seed=None):
        cfg = self.policy.config
        noise = torch.randn((cfg["chunk_size"], cfg["max_action_dim"]),
                            generator=torch.Generator().manual_seed(int(seed or 0) % 2**63))
        out = self.policy.sample_actions(a15.Observation(views=images, state=state, task=task), noise,
                                         "accumulated", cache_foresight=True)

        class Chunk:
            actions = out["actions"]
        return Chunk()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("episodes", type=Path, nargs="+")
    p.add_argument("--every", type=int, default=None, help="a chunk every N observations (n_action_steps)")
    p.add_argument("--closed-loop", type=int, default=0, help="also N closed-loop trials with the PyTorch policy")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(1)
    print(json.dumps(chunk_mse(args.bundle, args.episodes, args.every)), flush=True)
    if args.closed_loop:
        from .. import closed_loop
        result = closed_loop.run(args.bundle, trials=args.closed_loop, seed=0, policy=TorchPolicy(args.bundle))
        print(json.dumps({k: v for k, v in result.items() if k != "trials_detail" and not isinstance(v, list)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
