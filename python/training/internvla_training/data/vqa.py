"""A tiny VQA set from the reaching task's scenes: questions about the blocks the top and wrist
cameras see ("what colour is the block on the left?" → "red"), for the fixed robot:VQA share of
training (control mode <vqa>)."""

from __future__ import annotations

import numpy as np

from ..sim import PlanarArmSim, vqa_pairs


class SimVqaDataset:
    """`size` (question, answer) samples, each from its own seeded scene at a random start pose.
    Samples: {"images": {camera: uint8}, "state": float32, "task": question, "answer": str,
    "mode": "vqa", "episode": "vqa_{i}", "frame": 0, "blocks": [(colour, column, row), …]}."""

    def __init__(self, size: int, seed: int = 0, split: str = "train"):
        self.size, self.seed, self.split = int(size), int(seed), split
        self._sim = PlanarArmSim()

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.size:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        obs = self._sim.reset(int(rng.integers(2**31)), split=self.split)
        pairs = vqa_pairs(self._sim.scene)
        question, answer = pairs[int(rng.integers(len(pairs)))]
        blocks = [(b.colour, b.column, b.row) for b in self._sim.scene.blocks]
        return {"images": obs.images, "state": obs.state.astype(np.float32), "task": question, "answer": answer,
                "mode": "vqa", "episode": f"vqa_{i}", "frame": 0, "blocks": blocks}
