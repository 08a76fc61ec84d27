"""A small in-memory stand-in for the simulator's dataset, with the same sample shape
(`samples.py`): a top and a wrist view with coloured squares, the task names one colour, and the
50-step action chunk moves the joints from the state towards a target that depends on where that
square is. Used by the tests and for trying the trainer without episodes on disk."""

from __future__ import annotations

import numpy as np

from .. import a15

COLOURS = {"red": (220, 30, 30), "green": (30, 200, 30), "blue": (40, 60, 230)}


def embodiment(state_dim: int = 3, cameras=("top", "wrist")) -> a15.Embodiment:
    return a15.Embodiment(name="synthetic_arm", robot="synthetic_arm", control_mode="joint",
                          normalization="mean_std", cameras=list(cameras),
                          state_features=["observation.state"], state_reorder=list(range(state_dim)),
                          action_features=["action"], action_reorder=list(range(state_dim)),
                          action_delta=[True] * state_dim, action_gripper=[], clip_to_stats=False)


def samples(n: int, seed: int, state_dim: int = 3, size: int = 224, video: bool = True) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    names = list(COLOURS)
    for i in range(n):
        top = np.full((size, size, 3), 235, dtype=np.uint8)
        places = rng.uniform(0.15, 0.85, size=(len(names), 2))
        for (name, rgb), (u, v) in zip(COLOURS.items(), places):
            y, x, h = int(v * size), int(u * size), size // 12
            top[y - h:y + h, x - h:x + h] = rgb
        target_k = int(rng.integers(len(names)))
        u, v = places[target_k]
        target = np.array([2 * u - 1, 2 * v - 1, u * v][:state_dim] + [0.0] * max(0, state_dim - 3), dtype=np.float32)
        state = rng.uniform(-0.5, 0.5, state_dim).astype(np.float32)
        steps = np.linspace(0.0, 1.0, 51, dtype=np.float32)[1:, None]
        actions = (state[None, :] + steps * (target - state)[None, :]).astype(np.float32)
        wrist = np.full((size, size, 3), int(127 + 100 * state[0]), dtype=np.uint8)
        sample = {"images": {"top": top, "wrist": wrist}, "state": state, "actions": actions,
                  "task": f"reach the {names[target_k]} block", "subtask": f"move to the {names[target_k]} block",
                  "episode": f"synthetic-{seed}-{i}", "frame": 0}
        if video:
            clip = np.stack([top] * 5)
            for k in range(5):  # a grey marker moving towards the target square
                f = k / 4
                yy, xx = int((0.5 + f * (v - 0.5)) * size), int((0.5 + f * (u - 0.5)) * size)
                clip[k, max(0, yy - 6):yy + 6, max(0, xx - 6):xx + 6] = 60
            sample["video"] = clip
        out.append(sample)
    return out
