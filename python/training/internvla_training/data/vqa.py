"""A tiny VQA set from the reaching task's scenes: questions about the blocks the top and wrist
cameras see ("what colour is the block on the left?" → "red"), for the fixed robot:VQA share of
training (control mode <vqa>)."""

from __future__ import annotations

import numpy as np

from ..sim import PlanarArmSim, vqa_pairs
from ..sim.scene import BLOCKS


class SimVqaDataset:
    """`size` (question, answer) samples, each from its own seeded scene at a random start pose.
    Samples: {"images": {camera: uint8}, "state": float32, "task": question, "answer": str,
    "mode": "vqa", "episode": "vqa_{i}", "frame": 0, "blocks": [(colour, column, row), …]}.
    `blocks`: blocks per scene (min, max); `ask`: only questions starting with it ("where is": the
    place of a block). `cacheable=False`: samples carry no episode name ("episode": None), so the
    trainer's batcher keeps no pixels for them: a set of many fresh scenes, each drawn about once
    (20 000 cached scenes would hold ~12 GB at 112² views)."""

    def __init__(self, size: int, seed: int = 0, split: str = "train", blocks: tuple[int, int] = BLOCKS,
                 ask: str = "", cacheable: bool = True):
        self.size, self.seed, self.split, self.blocks, self.ask = int(size), int(seed), split, blocks, ask
        self.cacheable = cacheable
        self._sim = PlanarArmSim()

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.size:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        obs = self._sim.reset(int(rng.integers(2**31)), split=self.split, blocks=self.blocks)
        pairs = [p for p in vqa_pairs(self._sim.scene) if p[0].startswith(self.ask)]
        if not pairs:
            raise ValueError(f"scene {i}: no question starts with {self.ask!r}")
        question, answer = pairs[int(rng.integers(len(pairs)))]
        blocks = [(b.colour, b.column, b.row) for b in self._sim.scene.blocks]
        return {"images": obs.images, "state": obs.state.astype(np.float32), "task": question, "answer": answer,
                "mode": "vqa", "episode": f"vqa_{i}" if self.cacheable else None, "frame": 0, "blocks": blocks}
