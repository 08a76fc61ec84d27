"""A tiny VQA set from the reaching task's scenes: questions about the blocks the top and wrist
cameras see ("what colour is the block on the left?" → "red"), for the fixed robot:VQA share of
training (control mode <vqa>)."""

from __future__ import annotations

import numpy as np

from ..sim import PlanarArmSim, vqa_pairs
from ..sim.scene import BLOCKS


class _SeededScenes:
    """`size` scenes, scene i rendered from the seed [seed, i] at a random start pose."""

    def __init__(self, size: int, seed: int = 0, split: str = "train", blocks: tuple[int, int] = BLOCKS):
        self.size, self.seed, self.split, self.blocks = int(size), int(seed), split, blocks
        self._sim = PlanarArmSim()

    def __len__(self) -> int:
        return self.size

    def _scene(self, i: int):
        """(the scene's generator, after the draw that seeded the simulator; its first observation)."""
        if not 0 <= i < self.size:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        return rng, self._sim.reset(int(rng.integers(2**31)), split=self.split, blocks=self.blocks)


class SimVqaDataset(_SeededScenes):
    """`size` (question, answer) samples, each from its own seeded scene at a random start pose.
    Samples: {"images": {camera: uint8}, "state": float32, "task": question, "answer": str,
    "mode": "vqa", "episode": "vqa_{i}", "frame": 0, "blocks": [(colour, column, row), …]}.
    `blocks`: blocks per scene (min, max); `ask`: only questions starting with it ("where is": the
    place of a block). `cacheable=False`: samples carry no episode name ("episode": None), so the
    trainer's batcher keeps no pixels for them: a set of many fresh scenes, each drawn about once
    (20 000 cached scenes would hold ~12 GB at 112² views)."""

    def __init__(self, size: int, seed: int = 0, split: str = "train", blocks: tuple[int, int] = BLOCKS,
                 ask: str = "", cacheable: bool = True):
        super().__init__(size, seed, split, blocks)
        self.ask, self.cacheable = ask, cacheable

    def __getitem__(self, i: int) -> dict:
        rng, obs = self._scene(i)
        pairs = [p for p in vqa_pairs(self._sim.scene) if p[0].startswith(self.ask)]
        if not pairs:
            raise ValueError(f"scene {i}: no question starts with {self.ask!r}")
        question, answer = pairs[int(rng.integers(len(pairs)))]
        blocks = [(b.colour, b.column, b.row) for b in self._sim.scene.blocks]
        return {"images": obs.images, "state": obs.state.astype(np.float32), "task": question, "answer": answer,
                "mode": "vqa", "episode": f"vqa_{i}" if self.cacheable else None, "frame": 0, "blocks": blocks}


class SimPlaceDataset(_SeededScenes):
    """`size` robot-prompt samples labelled with their target's place only: each a fresh seeded scene
    at a random start pose, the robot instruction ("reach the red block") and the state, with the
    place word (`sim.scene.place_word`) as the subtask and no actions. They train the robot prompt's
    answer on many more scenes than the episodes hold (160 episodes invite memorising the place by
    the start pose), without the expert. `split="train"`: a held-out binding is never the target.
    Samples: {"images", "state", "task", "subtask", "episode": None, "frame": 0, "blocks"}."""

    def __getitem__(self, i: int) -> dict:
        _, obs = self._scene(i)
        scene = self._sim.scene
        return {"images": obs.images, "state": obs.state.astype(np.float32), "task": scene.instruction,
                "subtask": scene.target_block.place, "episode": None, "frame": 0,
                "blocks": [(b.colour, b.column, b.row) for b in scene.blocks]}


class Interleaved:
    """Two sample sets as one: index i takes `first[i // 2]` for even i, `second[i // 2]` for odd i,
    over twice the shorter set's length, so a uniform draw takes each half the time."""

    def __init__(self, first, second):
        self.first, self.second = first, second

    def __len__(self) -> int:
        return 2 * min(len(self.first), len(self.second))

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(i)
        return (self.second if i % 2 else self.first)[i // 2]
