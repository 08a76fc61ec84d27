"""Which sample comes next in training.

`GroupedSampler` draws in two levels (the official recipe's grouped sampling): a source with
probability ∝ its weight, then an episode of that source ∝ frames^γ, then a frame of that episode
uniformly. γ = 1 gives every frame of a source the same chance; γ = 0 every episode; in between,
long episodes are damped. `probabilities()` gives the exact per-sample probabilities.

`RobotVqaMix` interleaves robot samples and VQA samples at a fixed ratio: every cycle of
robot + vqa draws holds exactly `vqa` VQA samples, at seeded positions within the cycle.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


class GroupedSampler:
    """Indices into `dataset` (an EpisodeDataset, or anything with `index` of FrameRef-likes and
    `sources`), `num_samples` per epoch, reproducible from `seed` (+ `set_epoch`)."""

    def __init__(self, dataset, source_weights: dict[str, float] | None = None, gamma: float = 0.5,
                 num_samples: int | None = None, seed: int = 0):
        self.gamma = float(gamma)
        self.seed = int(seed)
        self.epoch = 0
        episodes = [ref.episode for ref in dataset.index]
        self._samples_of: dict[int, list[int]] = {}
        for i, e in enumerate(episodes):
            self._samples_of.setdefault(e, []).append(i)
        self._episodes_of: dict[str, list[int]] = {}
        for e in sorted(self._samples_of):
            self._episodes_of.setdefault(dataset.sources[e], []).append(e)
        names = sorted(self._episodes_of)
        weights = dict.fromkeys(names, 1.0) if source_weights is None else dict(source_weights)
        unknown = set(weights) - set(names)
        if unknown:
            raise ValueError(f"source weights name unknown sources {sorted(unknown)}; the dataset has {names}")
        missing = [n for n in names if n not in weights]
        if missing:
            raise ValueError(f"sources {missing} have no weight (give every source one, 0 to leave it out)")
        if any(w < 0 for w in weights.values()) or sum(weights.values()) <= 0:
            raise ValueError(f"source weights must be ≥ 0 with a positive sum, got {weights}")
        self.sources = [n for n in names if weights[n] > 0]
        total = sum(weights[n] for n in self.sources)
        self.source_p = np.array([weights[n] / total for n in self.sources])
        self.episode_p = {}
        for n in self.sources:
            sizes = np.array([len(self._samples_of[e]) for e in self._episodes_of[n]], np.float64)
            w = sizes ** self.gamma
            self.episode_p[n] = w / w.sum()
        self.num_samples = int(num_samples if num_samples is not None else len(episodes))

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[int]:
        rng = np.random.default_rng([self.seed, self.epoch])
        src = rng.choice(len(self.sources), size=self.num_samples, p=self.source_p)
        for s in src:
            name = self.sources[s]
            episodes = self._episodes_of[name]
            e = episodes[rng.choice(len(episodes), p=self.episode_p[name])]
            frames = self._samples_of[e]
            yield frames[int(rng.integers(len(frames)))]

    def probabilities(self, size: int) -> np.ndarray:
        """P(sample i) for i < size (the dataset length)."""
        p = np.zeros(size)
        for s, name in enumerate(self.sources):
            for e, pe in zip(self._episodes_of[name], self.episode_p[name], strict=True):
                frames = self._samples_of[e]
                p[frames] += self.source_p[s] * pe / len(frames)
        return p


class RobotVqaMix:
    """Yields ("robot", index) and ("vqa", index): per cycle of `robot + vqa` items exactly `vqa`
    VQA items at seeded positions; robot indices come from `robot_sampler`, VQA indices cycle
    through a seeded permutation of range(vqa_size)."""

    def __init__(self, robot_sampler, vqa_size: int, ratio: tuple[int, int] = (9, 1), seed: int = 0):
        robot, vqa = ratio
        if robot < 0 or vqa < 0 or robot + vqa == 0:
            raise ValueError(f"robot:VQA ratio must be two non-negative counts, not both zero, got {ratio}")
        if vqa and vqa_size <= 0:
            raise ValueError("a VQA share needs VQA samples (vqa_size is 0)")
        self.robot_sampler, self.vqa_size, self.ratio, self.seed = robot_sampler, int(vqa_size), (robot, vqa), seed

    def __iter__(self):
        robot, vqa = self.ratio
        rng = np.random.default_rng(self.seed)
        robot_it = iter(self.robot_sampler)
        order, q = rng.permutation(max(self.vqa_size, 1)), 0
        while True:
            cycle = np.array(["robot"] * robot + ["vqa"] * vqa)
            rng.shuffle(cycle)
            for kind in cycle:
                if kind == "robot":
                    try:
                        yield "robot", next(robot_it)
                    except StopIteration:
                        return
                else:
                    yield "vqa", int(order[q % len(order)])
                    q += 1
