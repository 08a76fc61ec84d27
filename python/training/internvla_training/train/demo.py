"""`python -m internvla_training demo --out DIR`: the demo bundle from scratch, seeded.

    python -m internvla_training demo --out DIR [--seed 0] [--train-episodes N] [--work DIR]
        [--stage0-steps N] [--grounding-steps N] [--stage1-steps N] [--stage2-steps N] [--batch B]
        [--lr LR] [--stage2-lr LR] [--grounding-lr LR] [--vqa N] [--vqa-per-batch K] [--threads 1]
        [--no-freeze-vision] [--subtask-prob P] [--n-action-steps N] [--layers LFLFLF] [--size F=V]
        [--no-inference-prefix] [--no-freeze-vlm-stage2] …

Steps: expert episodes of the planar-arm task (internvla_training.sim: `--train-episodes` training
episodes and 2 held-out-binding demo episodes, ROS 2 MCAP) → the MCAP dataset (the runtime's `[mcap]`
alignment) and synthetic VQA sets of freshly rendered scenes → stats, the task tokenizer and the FAST
fit on the training actions → stage 0 (the tiny Wan on the episodes' frames, then frozen) → the
grounding stage (CE on "where is the X block?" and on place-labelled robot prompts of fresh scenes,
the pretrained VLM's role) → stage 1 → stage 2
→ DIR: the bundle in the official layout (config.json, model.safetensors, stats.json, vlm/),
embodiment.toml with the `[mcap]` map, fast/ (the FAST tokenizer of the labels), planar_arm.urdf,
episodes/ (the 2 held-out demo episodes), training/ (losses.csv, losses.png, report.json).
Single-threaded by default: on a shared 2-core machine one thread was several times faster per step
than two. The defaults are the recipe measured in examples/demo/README.md (learning rates ≤ 5e-4: at
2e-3 the tiny VLM sat on a constant answer; the vision tower frozen at its seeded init; six layers
L F L F L F and a 96-wide text model; places named by one word; robot prompts as at inference, the
place labelled on each; robot prompts of fresh scenes beside "where is" in the grounding stage; the
VLM frozen in stage 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import torch

from .. import a15

from ..sim.scene import place_word, places
from .trainer import Trainer, TrainSettings

DEMO_HELDOUT_EPISODES = 2
# The demo's widths where they differ from ModelSize's: a text width of 96 instead of 64. After
# 3000 grounding steps its robot prompt found the named block on 72.5 % of fresh trained-binding
# scenes and 40 % of held-out ones (64 wide, four heads: 59 / 15 %; 128 wide sat on a constant
# answer), and the full recipe went from 49 to 52 % in closed loop over 200 trials (examples/demo/
# README.md, 2026-12-24). `--size` overrides these.
DEMO_SIZE = {"hidden": 96, "intermediate": 192}
SINGLE_BLOCK_SEED_OFFSET = 1_000_003
GROUNDING_SEED_OFFSET = 2_000_003
PLACE_SEED_OFFSET = 3_000_017
GROUNDING_PLACE_SEED_OFFSET = 4_000_037


def demo_embodiment(toml_text: str, delta: bool = True) -> a15.Embodiment:
    """The bundle's embodiment: the simulator's (two cameras, joint targets, clip to stats), identity
    reorder into the model's slots; with `delta` the policy predicts the targets relative to the
    state (the runtime adds the state back), so a chunk starts where the arm is."""
    import tomllib
    d = tomllib.loads(toml_text)
    dim = int(d["state"]["dim"])
    return a15.Embodiment(name=d["name"], robot=d["robot"], control_mode=d["control_mode"],
                          normalization=d.get("normalization", "mean_std"), cameras=list(d["cameras"]),
                          state_features=list(d["state"]["features"]), state_reorder=list(range(dim)),
                          action_features=list(d["action"]["features"]),
                          action_reorder=list(range(int(d["action"]["dim"]))),
                          action_delta=[True] * dim if delta else [bool(x) for x in d["action"].get(
                              "delta", [False] * dim)],
                          action_gripper=[], clip_to_stats=bool(d["action"].get("clip_to_stats", False)))


def place_subtask(metadata: dict) -> str | None:
    """The subtask label of a simulator episode: the named block's place as one word
    (`sim.scene.place_word`: "farleft"), from the episode's MCAP metadata record (sim/episodes.py
    writes target_row and target_column). None for an episode without them (no subtask label then)."""
    record = metadata.get("episode", {})
    row, column = record.get("target_row"), record.get("target_column")
    return place_word(row, column) if row and column else None


class DemoSamples:
    """The dataset as the demo trains on it.

    - `subtask`: each sample carries its episode's `place_subtask` as the subtask label. In the
      official layout the assistant turn is then "{subtask}; {FAST}" (for `subtask_prob` of the
      samples), so the CE asks the generation prompt's last token, which the expert reads at
      inference, for the named block's place: a direct label for the colour-to-place binding the
      policy has to learn (without it the tiny policy reached the named block no more often than a
      random block after 1200 steps, measured 2026-12-23).
    - `early`, `weight`: each episode's first `early` frames listed `weight` times (an expert episode
      reaches its block in ~10-15 frames and then holds still, so uniform frames are mostly "stay
      put" chunks). weight 1 (the default): the dataset as it is (weight 4 alone did not help,
      2026-12-16).
    - `first_frames` > 0: only each episode's first frames. Later frames hand the policy a shortcut:
      the binned state in the prompt says where the arm is going (a held arm sits on its block), so
      a tiny VLM trained on every frame learned to predict from the state and never from its images
      (measured 2026-12-23: swapping the images moved the logits by 0.003, the state by 4.1).
    - `subtask_frames` > 0: the subtask CE-labelled only on each episode's first frames, where the
      arm is still near its start pose and the binned state cannot tell the place (the same
      shortcut, for the answer alone). Later frames keep the subtask in their text, unlabelled
      ("label_subtask": False), so the answer position is never trained to predict a FAST token."""

    def __init__(self, dataset, early: int = 15, weight: int = 1, subtask: bool = True, first_frames: int = 0,
                 subtask_frames: int = 0):
        if weight < 1:
            raise ValueError(f"--early-weight {weight}: must be at least 1")
        if first_frames < 0:
            raise ValueError(f"--first-frames {first_frames}: must be 0 (every frame) or more")
        self.dataset = dataset
        self.order = [i for i, ref in enumerate(dataset.index) if not first_frames or ref.frame < first_frames]
        if weight > 1:
            self.order += [i for i in self.order if dataset.index[i].frame < early] * (weight - 1)
        self.subtasks = [place_subtask(ep.metadata) if subtask else None for ep in dataset.episodes]
        if subtask_frames < 0:
            raise ValueError(f"--subtask-frames {subtask_frames}: must be 0 (every frame) or more")
        self.subtask_frames = subtask_frames

    def __len__(self) -> int:
        return len(self.order)

    def __getitem__(self, i: int) -> dict:
        index = self.order[i]
        sample = self.dataset[index]
        ref = self.dataset.index[index]
        subtask = self.subtasks[ref.episode]
        if subtask:
            sample["subtask"] = subtask
            if self.subtask_frames and ref.frame >= self.subtask_frames:
                sample["label_subtask"] = False
        return sample


def layer_pattern(text: str) -> tuple[str, ...]:
    """"LFLF" → (linear_attention, full_attention, …)."""
    names = {"L": a15.LINEAR, "F": a15.FULL}
    bad = sorted(set(text.upper()) - set(names))
    if not text or bad:
        raise SystemExit(f"--layers {text!r}: expected a string of L (Gated DeltaNet) and F (full attention)")
    return tuple(names[c] for c in text.upper())


def set_size(size, item: str) -> None:
    """One `--size FIELD=VALUE` override of a numeric ModelSize field (integer or float)."""
    name, _, value = item.partition("=")
    kinds = {f.name: (int if f.type in ("int", int) else float) for f in dataclasses.fields(size)
             if f.type in ("int", int, "float", float)}
    try:
        setattr(size, name, kinds[name](value))
    except (KeyError, ValueError):
        raise SystemExit(f"--size {item!r}: expected FIELD=NUMBER with FIELD one of {sorted(kinds)}") from None


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m internvla_training demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--work", type=Path, help="episodes, logs, checkpoints (default OUT.work)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-episodes", type=int, default=160)
    p.add_argument("--single-block-episodes", type=int, default=0,
                   help="extra training episodes whose scene holds only the named block: the place can be "
                        "read from the image alone, an easy case next to the colour-to-place binding")
    p.add_argument("--vqa", type=int, default=50_000,
                   help="VQA scenes mixed into stages 1 and 2 (--vqa-per-batch of each batch), each rendered when drawn")
    p.add_argument("--stage0-steps", type=int, default=100)
    p.add_argument("--grounding-steps", type=int, default=6000,
                   help="steps of the grounding stage before stage 1: CE on 'where is the X block?' VQA "
                        "over fresh scenes alone (0: none)")
    p.add_argument("--grounding-lr", type=float, default=3e-4)
    p.add_argument("--stage1-steps", type=int, default=1500)
    p.add_argument("--stage2-steps", type=int, default=1200)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-4, help="stage 1's peak learning rate")
    p.add_argument("--stage2-lr", type=float, default=5e-4, help="stage 2's peak learning rate")
    p.add_argument("--vqa-blocks", type=int, nargs=2, metavar=("MIN", "MAX"),
                   help="blocks per VQA scene (default: the episodes' 2 to 3; 1 3 adds lone-block scenes, "
                        "where the place is read without finding a colour)")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--first-frames", type=int, default=0,
                   help="train on each episode's first N frames only (0: every frame)")
    p.add_argument("--subtask-frames", type=int, default=0,
                   help="label the subtask on each episode's first N frames only (0: every frame): later frames' "
                        "binned state already tells where the arm is going")
    p.add_argument("--early-frames", type=int, default=15, help="frames from each episode start drawn more often")
    p.add_argument("--early-weight", type=int, default=1, help="how many times more (1: uniform frames)")
    p.add_argument("--flow-real-dims", action=argparse.BooleanOptionalAction, default=True,
                   help="flow MSE over the arm's joints only (default; --no-flow-real-dims: all 32 action "
                        "slots, as the official loss)")
    p.add_argument("--flow-samples", type=int, default=4,
                   help="(t, noise) draws per robot sample in the flow loss (1: the official single draw)")
    p.add_argument("--layers", default="LFLFLF",
                   help="layer pattern of the VLM and the expert, L = Gated DeltaNet, F = gated full attention "
                        "(default LFLFLF: the expert reads the K/V at each full-attention layer's input, so "
                        "with LFLF what the last layer works out never reached it)")
    p.add_argument("--subtask", action=argparse.BooleanOptionalAction, default=True,
                   help="label each sample with its target's place (\"farleft\") as the subtask text "
                        "(default; --no-subtask: FAST tokens only)")
    p.add_argument("--subtask-prob", type=float, default=1.0,
                   help="share of stage 2's robot samples whose assistant turn carries the subtask (default 1; "
                        "with --no-inference-prefix the expert then reads it, which it never has at inference: "
                        "there 0.5 took closed-loop success from 34 %% to 18 %%, 2026-12-24)")
    p.add_argument("--inference-prefix", action=argparse.BooleanOptionalAction, default=True,
                   help="robot samples get the prompt of inference (Output: <Subtask, Action>) and the expert's "
                        "training prefix ends at the generation prompt, so the subtask can be labelled on every "
                        "sample without the expert reading it (default); --no-inference-prefix: the official "
                        "training layout")
    p.add_argument("--freeze-vlm-stage2", action=argparse.BooleanOptionalAction, default=True,
                   help="stage 2 trains the expert, its heads and the foresight path only; the VLM keeps its "
                        "stage-1 grounding (default)")
    p.add_argument("--stage1-subtask-prob", type=float, default=1.0,
                   help="the same in stage 1 (CE only, the expert is not trained there)")
    p.add_argument("--place-label-scenes", action="store_true",
                   help="half of each batch's VQA slots in stages 1 and 2 go to fresh robot-prompt scenes "
                        "labelled with their place alone (data.SimPlaceDataset: no actions)")
    p.add_argument("--grounding-place-scenes", action=argparse.BooleanOptionalAction, default=True,
                   help="half of the grounding stage's samples are fresh robot-prompt scenes at a start pose, "
                        "labelled with their place (data.SimPlaceDataset), so the robot prompt learns to find the "
                        "named block on as many scenes as the \"where is\" question, beside it (default; the "
                        "episodes alone left it at 29 %% on fresh scenes, 2026-12-24)")
    p.add_argument("--vqa-per-batch", type=int, default=2, help="VQA samples in each batch of stages 1 and 2")
    p.add_argument("--size", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a ModelSize width or depth (hidden, intermediate, heads, head_dim, vision_hidden, "
                        "vision_depth, vision_heads, expert_hidden, …); repeatable")
    p.add_argument("--freeze-vision", action=argparse.BooleanOptionalAction, default=True,
                   help="keep the vision tower at its seeded init after stage 0 (its random features "
                        "carry the blocks' places; trained from scratch at the LM's rate it lost them)")
    p.add_argument("--train-merger", action=argparse.BooleanOptionalAction, default=False,
                   help="with the vision tower frozen, still train its merger (the 2x2 merge MLP into the LM)")
    p.add_argument("--n-action-steps", type=int, default=10,
                   help="the bundle's n_action_steps: actions executed per chunk before the policy re-plans "
                        "(closed-loop and `internvla infer` default to it; the official default is the whole "
                        "50-step chunk, open loop for 5 s)")
    p.add_argument("--delta-actions", action="store_true",
                   help="predict the targets relative to the state (the runtime adds the state back); default: "
                        "absolute joint targets, whose chunk ends at the named block's IK whatever the start")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    chunk = a15.POLICY_CONFIG_DEFAULTS["chunk_size"]
    if not 1 <= args.n_action_steps <= chunk:
        raise SystemExit(f"--n-action-steps {args.n_action_steps}: expected 1 to the chunk's {chunk}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    from ..data import EpisodeDataset, Interleaved, SimPlaceDataset, SimVqaDataset
    from ..sim import URDF_PATH
    from ..sim.episodes import generate_episodes
    from ..sim.scene import BLOCKS

    clock = time.perf_counter()
    work = args.work or args.out.with_name(args.out.name + ".work")
    episodes = work / "episodes"
    train_paths = generate_episodes(episodes / "train", args.train_episodes, args.seed, "train")
    if args.single_block_episodes:  # their own seed stream: never the same scenes as the others
        train_paths += generate_episodes(episodes / "single_block", args.single_block_episodes,
                                         args.seed + SINGLE_BLOCK_SEED_OFFSET, "train", blocks=(1, 1))
    held_paths = generate_episodes(episodes / "heldout", DEMO_HELDOUT_EPISODES, args.seed, "heldout")
    toml_text = (episodes / "train" / "embodiment.toml").read_text()
    t_episodes = time.perf_counter() - clock
    dataset = EpisodeDataset.from_mcap(train_paths, episodes / "train" / "embodiment.toml")
    print(dataset.report(), flush=True)
    # Each VQA sample is its own scene, rendered when drawn and never cached: the VLM must learn
    # to find the named block in new scenes, not remember the training episodes' few hundred.
    vqa_blocks = tuple(args.vqa_blocks) if args.vqa_blocks else BLOCKS
    vqa = SimVqaDataset(args.vqa, seed=args.seed, cacheable=False, blocks=vqa_blocks)
    if args.place_label_scenes:
        vqa = Interleaved(vqa, SimPlaceDataset(args.vqa, seed=args.seed + PLACE_SEED_OFFSET, blocks=vqa_blocks))
    # The grounding stage's scenes: a seed stream of their own, one to three blocks (a lone block
    # is the easy case: its place is read without matching a colour).
    grounding = SimVqaDataset(10**6, seed=args.seed + GROUNDING_SEED_OFFSET, blocks=(1, 3), ask="where is",
                              cacheable=False)
    if args.grounding_place_scenes:
        grounding = Interleaved(grounding, SimPlaceDataset(10**6, seed=args.seed + GROUNDING_PLACE_SEED_OFFSET,
                                                           blocks=(1, 3)))
    s = TrainSettings(seed=args.seed)
    s.grounding.steps, s.grounding.lr, s.grounding.batch_size = args.grounding_steps, args.grounding_lr, args.batch
    s.size.layer_types = layer_pattern(args.layers)
    for item in [f"{k}={v}" for k, v in DEMO_SIZE.items()] + args.size:
        set_size(s.size, item)
    for sched, steps in ((s.stage0, args.stage0_steps), (s.stage1, args.stage1_steps), (s.stage2, args.stage2_steps)):
        sched.steps, sched.batch_size, sched.bf16 = steps, args.batch, args.bf16
    s.stage1.lr = args.lr
    s.stage2.lr = args.stage2_lr
    s.weights.flow_real_dims_only = args.flow_real_dims
    s.weights.flow_samples = args.flow_samples
    s.subtask_prob = args.subtask_prob
    s.stage1_subtask_prob = args.stage1_subtask_prob
    s.vqa_per_batch = args.vqa_per_batch
    s.freeze_vision = args.freeze_vision
    s.train_vision_merger = args.train_merger
    s.inference_prefix = args.inference_prefix
    s.freeze_vlm_stage2 = args.freeze_vlm_stage2
    s.single_token_words = tuple(place_word(row, column) for column, row in places())
    weighted = DemoSamples(dataset, args.early_frames, args.early_weight, subtask=args.subtask,
                           first_frames=args.first_frames, subtask_frames=args.subtask_frames)
    trainer = Trainer(weighted, demo_embodiment(toml_text, delta=args.delta_actions), work, s, vqa=vqa,
                      grounding=grounding)
    times = trainer.run_all()
    trainer.policy.config["n_action_steps"] = args.n_action_steps
    mcap = toml_text[toml_text.index("[mcap]"):]
    trainer.export(args.out, mcap)
    shutil.copyfile(URDF_PATH, args.out / Path(URDF_PATH).name)
    (args.out / "episodes").mkdir(exist_ok=True)
    for p in held_paths:
        shutil.copyfile(p, args.out / "episodes" / p.name)
    (args.out / "training").mkdir(exist_ok=True)
    for name in ("losses.csv", "losses.png", "skipped.json"):
        shutil.copyfile(work / name, args.out / "training" / name)
    report = {"seed": args.seed, "train_episodes": args.train_episodes,
              "single_block_episodes": args.single_block_episodes, "train_samples": len(dataset),
              "dataset": dataset.report(), "vqa_samples": len(vqa), "batch": args.batch, "threads": args.threads,
              "steps": {"stage0": args.stage0_steps, "grounding": args.grounding_steps, "stage1": args.stage1_steps,
                        "stage2": args.stage2_steps},
              "grounding_lr": args.grounding_lr,
              "lr": args.lr, "stage2_lr": s.stage2.lr, "vqa_blocks": list(vqa_blocks),
              "place_label_scenes": args.place_label_scenes,
              "grounding_place_scenes": args.grounding_place_scenes, "first_frames": args.first_frames, "subtask_frames": args.subtask_frames, "early_frames": args.early_frames, "early_weight": args.early_weight,
              "flow_real_dims_only": args.flow_real_dims,
              "flow_samples": args.flow_samples, "subtask": args.subtask,
              "subtask_prob": args.subtask_prob,
              "stage1_subtask_prob": args.stage1_subtask_prob, "inference_prefix": args.inference_prefix,
              "freeze_vlm_stage2": args.freeze_vlm_stage2, "vqa_per_batch": args.vqa_per_batch, "layers": [str(x) for x in s.size.layer_types],
              "size": dataclasses.asdict(s.size), "bf16": args.bf16, "delta_actions": args.delta_actions, "freeze_vision": args.freeze_vision, "train_merger": args.train_merger, "n_action_steps": args.n_action_steps,
              "skipped": dict(trainer.skips.counts),
              "seconds": {"episodes": round(t_episodes, 1), **{k: round(v, 1) for k, v in times.items()},
                          "total": round(time.perf_counter() - clock, 1)}}
    (args.out / "training" / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report["seconds"]))
    return 0


