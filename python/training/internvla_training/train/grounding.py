"""The grounding check: does a freshly built demo VLM learn to read the named block's place from
its images? Stage-1 CE only, every sample labelled with its place (one word, "farleft") as the subtask
text; every `--every` steps it prints the first subtask token's accuracy (the whole place: chance 1/6;
bundles made before the one-word places answered "far left", whose first token is the row, chance 50 %)
on training frames and on frames of episodes never trained on. Minutes on one thread, so it is the
quick check between recipe changes (examples/demo/README.md has the runs).

    python -m internvla_training.train.grounding --out /tmp/g --episodes 300 --blocks 1 1 --first 2
    python -m internvla_training.train.grounding --out /tmp/g --copy-control   # the answer in the text

`--copy-control` appends the answer's first word to the instruction: a copy task the VLM learns in
a few hundred steps, which tells a broken loss or label apart from a VLM that cannot see.

    python -m internvla_training.train.grounding --bundle examples/demo [--scenes 96]

measures a trained bundle's VLM instead (PyTorch, as loaded from disk): the first answer token's
accuracy on fresh "where is the X block?" scenes of one block and of two to three, on the robot
prompt of inference (trained and held-out bindings: the place answer the expert follows), and on
"where is" asked about the held-out scenes' named block, as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from ..data import EpisodeDataset, SimVqaDataset
from ..sim.episodes import generate_episodes
from .demo import DemoSamples, demo_embodiment, set_size
from .losses import ce_loss, prefix_forward
from .samples import IGNORE
from .trainer import Trainer, TrainSettings


class CopyControl:
    """The dataset with the answer's first word appended to each instruction."""

    def __init__(self, inner):
        self.inner = inner

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, i: int) -> dict:
        sample = self.inner[i]
        answer = sample.get("answer", sample.get("subtask", ""))
        sample["task"] = f'{sample["task"]} {answer.split()[0]}'
        return sample


def first_label(labels: torch.Tensor) -> int:
    """Index of a row's first labelled token."""
    return int(torch.nonzero(labels != IGNORE)[0])


def first_token_accuracy(policy, batcher, samples: list[dict]) -> float:
    """How often the generation prompt's last token predicts the first label token."""
    net = policy.net
    was_training = net.training
    net.eval()
    hits = 0
    with torch.no_grad():
        for i in range(0, len(samples), 16):
            batch = batcher.make(samples[i:i + 16])
            logits, _ = prefix_forward(policy, batch)
            for row, labels in enumerate(batch.labels):
                first = first_label(labels)
                hits += int(logits[row, first - 1].argmax() == labels[first])
    net.train(was_training)
    return hits / max(1, len(samples))


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m internvla_training.train.grounding", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, help="work folder (episodes, tokenizer, history.json)")
    p.add_argument("--bundle", type=Path, help="measure this bundle's VLM instead of training one")
    p.add_argument("--scenes", type=int, default=96, help="with --bundle: fresh scenes per block count")
    p.add_argument("--episodes", type=int, default=300, help="training episodes (distinct scenes)")
    p.add_argument("--episode-steps", type=int, default=40, help="frames per generated episode")
    p.add_argument("--blocks", type=int, nargs=2, default=(1, 1), metavar=("MIN", "MAX"),
                   help="blocks per scene (1 1: the place is in the image alone)")
    p.add_argument("--first", type=int, default=2, help="train on each episode's first N frames")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--every", type=int, default=500)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=5e-4, help="AdamW peak (at 2e-3 the tiny VLM sat on a constant answer)")
    p.add_argument("--size", action="append", default=[], metavar="FIELD=VALUE", help="ModelSize override")
    p.add_argument("--vqa-scenes", type=int, default=0,
                   help="train on this many freshly rendered VQA scenes (\"where is the red block?\" → "
                        "\"farleft\") instead of the episodes' robot samples")
    p.add_argument("--freeze-vision", action="store_true", help="keep the vision tower (patch embed to merger) at its init")
    p.add_argument("--first-token-only", action="store_true", help="label only the answer's first token")
    p.add_argument("--copy-control", action="store_true", help="append the answer's first word to the instruction")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if (args.out is None) == (args.bundle is None):
        p.error("give --out DIR (train a fresh VLM) or --bundle DIR (measure a trained one)")
    return args


def bundle_accuracy(bundle: Path, scenes: int, seed: int = 424_242) -> dict[str, float]:
    """First answer-token accuracy of a bundle's VLM on fresh scenes (seed streams of their own):
    "where is the X block?" per block count; the robot prompt of inference ("reach the X block",
    the state, "Output: <Subtask, Action>") answered with the named block's place, on trained and on
    held-out bindings; and "where is" asked about the named block of the held-out-binding scenes
    (the same VLM's answer to the question the robot prompt stands for)."""
    from ..a15.bundle import load_bundle
    from ..data import SimPlaceDataset
    from .samples import Batcher
    policy = load_bundle(bundle)
    batcher = Batcher(policy, None, subtask_prob=1.0, inference_prefix=True)
    out = {}
    for blocks in ((1, 1), (2, 3)):
        data = SimVqaDataset(scenes, seed=seed, blocks=blocks, ask="where is", cacheable=False)
        out[f"{blocks[0]}-{blocks[1]} blocks"] = first_token_accuracy(policy, batcher, [data[i] for i in range(scenes)])
    robot = {}
    for split in ("train", "heldout"):
        scenes_of_split = SimPlaceDataset(scenes, seed=seed + 1, split=split)
        robot[split] = [scenes_of_split[i] for i in range(scenes)]
    for split, samples in robot.items():
        out[f"robot prompt, {split} bindings"] = first_token_accuracy(policy, batcher, samples)
    asked = [{"images": s["images"], "state": s["state"], "answer": s["subtask"], "mode": "vqa", "episode": None,
              "frame": 0, "task": s["task"].replace("reach the ", "where is the ") + "?"} for s in robot["heldout"]]
    out["where is, heldout bindings"] = first_token_accuracy(policy, batcher, asked)
    return out


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(1)
    if args.bundle is not None:
        print(json.dumps({"bundle": str(args.bundle), **bundle_accuracy(args.bundle, args.scenes)}))
        return 0
    torch.manual_seed(args.seed)
    blocks = tuple(args.blocks)
    eps = args.out / "episodes"
    train = generate_episodes(eps / "train", args.episodes, args.seed, "train", args.episode_steps, blocks=blocks)
    test = generate_episodes(eps / "test", 40, args.seed + 999, "train", args.episode_steps, blocks=blocks)
    toml = eps / "train" / "embodiment.toml"
    data = DemoSamples(EpisodeDataset.from_mcap(train, toml), subtask=True, first_frames=args.first)
    held = DemoSamples(EpisodeDataset.from_mcap(test, toml), subtask=True, first_frames=1)
    robot = data
    if args.vqa_scenes:
        data, held = (SimVqaDataset(n, seed, blocks=blocks, ask="where is", cacheable=False)
                      for n, seed in ((args.vqa_scenes, args.seed), (80, args.seed + 999)))
    if args.copy_control:
        data, held = CopyControl(data), CopyControl(held)
    settings = TrainSettings(seed=args.seed)
    for item in args.size:
        set_size(settings.size, item)
    # The stats, the tokenizer corpus and the FAST fit come from the robot episodes either way.
    trainer = Trainer(robot, demo_embodiment(toml.read_text()), args.out / "work", settings,
                      vqa=[data[i] for i in range(min(64, len(data)))] if args.vqa_scenes else None, log=lambda *_: None)
    trainer.prepare()
    policy, batcher = trainer.policy, trainer.batcher
    batcher.subtask_prob = 1.0
    net = policy.net
    net.train()
    net.model.learnable_tokens.requires_grad_(False)
    if args.freeze_vision:
        net.vlm.model.visual.requires_grad_(False)
    params = [q for q in net.parameters() if q.requires_grad]
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)
    train_eval = [data[i] for i in range(0, len(data), max(1, len(data) // 64))][:64]
    held_eval = [held[i] for i in range(len(held))]
    gen = torch.Generator().manual_seed(args.seed)
    history, clock = [], time.perf_counter()
    for step in range(1, args.steps + 1):
        for group in opt.param_groups:
            group["lr"] = args.lr * min(1.0, step / 50)
        batch = batcher.make([data[i] for i in torch.randint(len(data), (args.batch,), generator=gen).tolist()], gen)
        if args.first_token_only:
            for labels in batch.labels:
                labels[first_label(labels) + 1:] = IGNORE
        logits, _ = prefix_forward(policy, batch)
        loss = ce_loss(logits, batch.labels)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        if step % args.every == 0 or step == args.steps:
            row = {"step": step, "ce": round(float(loss.detach()), 3),
                   "train_acc": first_token_accuracy(policy, batcher, train_eval),
                   "heldout_acc": first_token_accuracy(policy, batcher, held_eval),
                   "seconds": round(time.perf_counter() - clock)}
            history.append(row)
            print(json.dumps(row), flush=True)
    (args.out / "history.json").write_text(json.dumps(history, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
