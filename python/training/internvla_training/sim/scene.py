"""The reaching task's scenes: 2–3 coloured blocks on six table places, one of them named by the
instruction ("reach the red block").

Places: the table's reachable area is cut into three columns (the left, centre and right thirds of
the table) and two rows (near, far). Each block sits on its own place, jittered by up to
`JITTER` m, so a place is a region, not a point, and blocks never overlap. Discrete places with a
little jitter keep the task learnable by a tiny policy in minutes (finding the named colour and
reading off its place) while the jitter still demands looking at the image.

Compositional held-out binding: `HELDOUT_BINDINGS` lists (colour, column) pairs that are never the
*target* of a training episode. Such a block may still appear as a distractor in training, and
the colour and the column are each targets in training with other partners, so a policy that
reaches them composes "red" and "left" without ever having been asked for "red on the left".
The held-out demo episodes and a fixed fraction of the closed-loop trials use exactly these
bindings, and closed loop reports their success separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (225, 35, 35),
    "green": (30, 185, 60),
    "blue": (40, 95, 240),
    "yellow": (245, 215, 30),
}
COLUMNS = ("left", "centre", "right")
ROWS = ("near", "far")
COLUMN_X = {"left": -0.25, "centre": 0.0, "right": 0.25}  # m, the thirds of the table (render.py)
ROW_Y = {"near": 0.30, "far": 0.55}                     # m from the shoulder
JITTER = 0.03          # m, uniform in x and y around the place centre
BLOCK_SIZE = 0.14      # m, edge of a (square) block: ~31 px in the top camera
SUCCESS_RADIUS = 0.06  # m from the named block's centre: the tool is over the block

# (colour, column) pairs never the target of a training episode (see the module doc).
HELDOUT_BINDINGS: frozenset[tuple[str, str]] = frozenset({("red", "left")})

SPLITS = ("train", "heldout")


@dataclass(frozen=True)
class Block:
    colour: str
    column: str
    row: str
    xy: tuple[float, float]

    @property
    def binding(self) -> tuple[str, str]:
        return self.colour, self.column

    @property
    def place(self) -> str:
        return place_word(self.row, self.column)


@dataclass(frozen=True)
class Scene:
    blocks: tuple[Block, ...]
    target: int  # index into blocks

    @property
    def target_block(self) -> Block:
        return self.blocks[self.target]

    @property
    def instruction(self) -> str:
        return instruction_for(self.target_block.colour)

    @property
    def heldout(self) -> bool:
        return self.target_block.binding in HELDOUT_BINDINGS


def instruction_for(colour: str) -> str:
    return f"reach the {colour} block"


def place_word(row: str, column: str) -> str:
    """A place's name as one word ("farleft"): the subtask label and the "where is" answer. One word
    is one token of the task tokenizer, so the generation prompt's last position, the one whose K/V
    the expert reads at inference, has to predict the whole place; with "far left" it predicted
    only the row and the column was left to the next token, which the expert never sees (of the
    "far left" bundle's closed-loop misses, 11 of 23 ended at an empty place in the named block's
    row or column, 2026-12-24)."""
    return f"{row}{column}"


def places() -> list[tuple[str, str]]:
    """Every (column, row) place."""
    return [(c, r) for r in ROWS for c in COLUMNS]


BLOCKS = (2, 3)  # blocks per scene, uniform between these (inclusive)


def sample_scene(rng: np.random.Generator, split: str = "train", blocks: tuple[int, int] = BLOCKS) -> Scene:
    """A random scene. split="train": the target's binding is not held out; split="heldout": the
    target is a held-out binding (chosen uniformly among them). `blocks`: (fewest, most) blocks on
    the table; (1, 1) gives scenes whose target is the only block (the instruction then names what
    the image already shows: a curriculum's easy case)."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not one of {SPLITS}")
    lo, hi = blocks
    if not 1 <= lo <= hi <= len(COLOURS):
        raise ValueError(f"blocks {blocks}: expected 1 <= fewest <= most <= {len(COLOURS)} (one block per colour)")
    all_places = places()
    while True:
        n_blocks = int(rng.integers(lo, hi + 1))
        chosen = rng.choice(len(all_places), size=n_blocks, replace=False)
        colours = rng.choice(list(COLOURS), size=n_blocks, replace=False)
        if split == "heldout":
            colour, column = sorted(HELDOUT_BINDINGS)[int(rng.integers(len(HELDOUT_BINDINGS)))]
            # Put the held-out colour on a place of the held-out column, as the target.
            row = ROWS[int(rng.integers(len(ROWS)))]
            chosen[0] = all_places.index((column, row))
            if len(set(chosen.tolist())) < n_blocks:
                continue
            others = [c for c in COLOURS if c != colour]
            colours = [colour] + list(rng.choice(others, size=n_blocks - 1, replace=False))
        blocks = []
        for place, colour in zip(chosen, colours, strict=True):
            column, row = all_places[int(place)]
            jitter = rng.uniform(-JITTER, JITTER, size=2)
            blocks.append(Block(str(colour), column, row,
                                (COLUMN_X[column] + float(jitter[0]), ROW_Y[row] + float(jitter[1]))))
        if split == "heldout":
            return Scene(tuple(blocks), target=0)
        allowed = [k for k, b in enumerate(blocks) if b.binding not in HELDOUT_BINDINGS]
        if allowed:
            return Scene(tuple(blocks), target=int(rng.choice(allowed)))


# ------------------------------------------------------------------ VQA about the same scenes

def vqa_pairs(scene: Scene) -> list[tuple[str, str]]:
    """(question, answer) pairs a scene answers unambiguously: the colour on a column (when one
    block is there), the column of each colour, and how many blocks there are."""
    pairs = []
    for column in COLUMNS:
        on = [b for b in scene.blocks if b.column == column]
        if len(on) == 1:
            pairs.append((f"what colour is the block on the {column}?", on[0].colour))
    for b in scene.blocks:
        pairs.append((f"where is the {b.colour} block?", b.place))
    pairs.append(("how many blocks are on the table?", str(len(scene.blocks))))
    return pairs
