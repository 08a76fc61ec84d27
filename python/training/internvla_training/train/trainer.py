"""The stages of one training run (spec/official_model.md §7, §8) on a dataset of samples
(`samples.py`): data checks and stats → task tokenizer → FAST fit → stage 0 (the Wan generator on
the episodes' frames, then frozen) → [grounding: CE on VQA and place-labelled samples alone] → stage 1 (CE) → stage 2 (CE + α·video + β·flow) →
export in the official layout.

`dataset` is anything with `len()` and `[i] → sample` (the simulator's `EpisodeDataset`, or a list);
`vqa` an optional sequence of VQA samples mixed in at a fixed ratio per batch; `grounding` an
optional sequence of VQA samples (and robot prompts labelled with their subtask alone, no actions)
for the grounding stage before stage 1.

The grounding stage stands in for what the real A1.5 inherits from its pretrained Qwen3.5: a VLM
that finds a named object in an image. A tiny VLM trained from scratch does not learn that inside
stage 1, where the FAST tokens are most of the CE's label tokens and a few hundred episodes invite
memorising them (measured 2026-12-24: after 3000 stage-1 steps the demo VLM named the target's
row at chance even on its own training frames), while CE on VQA alone over many fresh scenes
does (91 % on new two-to-three-block scenes after 7000 steps at lr 2e-4).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from internvla_ref.fast import FastReference

from .. import a15
from . import assets, loop
from .losses import LossWeights, compute_losses
from .samples import Batcher, BadSample, SkipLog, check_robot_sample, state_action_stats
from .video import TaskContext, VideoGenerator, load_generator, tiny_generator, video_flow_loss


@dataclasses.dataclass
class TrainSettings:
    seed: int = 0
    size: assets.ModelSize = dataclasses.field(default_factory=assets.ModelSize)
    stage0: loop.Schedule = dataclasses.field(default_factory=lambda: loop.Schedule(steps=100, lr=2e-3, batch_size=8))
    grounding: loop.Schedule = dataclasses.field(default_factory=lambda: loop.Schedule(steps=0, lr=3e-4))
    stage1: loop.Schedule = dataclasses.field(default_factory=lambda: loop.Schedule(steps=100, lr=2e-3))
    stage2: loop.Schedule = dataclasses.field(default_factory=lambda: loop.Schedule(steps=300, lr=1e-3))
    weights: LossWeights = dataclasses.field(default_factory=LossWeights)
    vqa_per_batch: int = 1  # robot : VQA = (batch − this) : this, when VQA samples are given
    subtask_prob: float = 0.5  # share of robot samples whose assistant turn carries their subtask (stage 2)
    # The same in stage 1 (CE only): there the expert, which reads the subtask text when it is in
    # the prefix but never has it at inference (spec §5's train/test asymmetry), is not trained, so
    # every sample can carry the label.
    stage1_subtask_prob: float = 0.5
    fast_vocab: int = 1024
    fast_scale: float = 10.0
    wan_dir: Path | None = None  # a diffusers Wan directory; None: the tiny one, trained in stage 0
    stats_samples: int = 2000  # samples read for stats and the FAST fit (evenly spaced)
    # Keep the vision tower (patch embedding to merger) at its seeded init in the grounding stage and
    # stages 1 and 2. A tiny tower trained from scratch at the LM's learning rate lost the block's
    # place from its tokens within a few hundred steps (measured 2026-12-24: the VLM named a lone
    # block's row at 73 % of its training scenes after 250 steps, then at chance for good), while
    # the frozen init tower's tokens carry it (a linear probe reads the row at 98.8 %).
    freeze_vision: bool = False
    # With `freeze_vision`: still train the vision tower's merger (the 2×2 patch merge and its MLP
    # into the LM's width), so the tokens the LM reads can come to separate the blocks' colours
    # while the patch features below stay at their seeded init.
    train_vision_merger: bool = False
    # Words the task tokenizer must keep as one token each (the demo's place names: the generation
    # prompt's last position then predicts a whole place). They join the tokenizer's corpus, and
    # `prepare` fails before any training step if one of them still takes several tokens.
    single_token_words: tuple[str, ...] = ()
    # Train on the prompt of inference (`Batcher.inference_prefix`): robot prompts request the eval
    # output "<Subtask, Action>" and the expert's prefix ends at the generation prompt, so stage 2
    # can keep the subtask CE on every sample (the VLM's last position keeps predicting the place)
    # without the expert learning to read an answer text it never has at inference (spec §5's
    # asymmetry). Off: the official training layout.
    inference_prefix: bool = False
    # Stage 2 trains only what the VLM does not hold (the expert, its heads, the foresight path):
    # the VLM keeps the grounding of the grounding stage and stage 1, which stage 2's flow and
    # video losses eroded otherwise (demo, 2026-12-24: "where is" accuracy on 2-3-block scenes
    # 72 % after stage 1, 45 % after a stage 2 that trained the VLM too, closed loop 30.5 → 38 %).
    freeze_vlm_stage2: bool = False


def evenly(n_total: int, n: int) -> list[int]:
    return sorted(set(np.linspace(0, n_total - 1, min(n, n_total)).astype(int).tolist()))


class Trainer:
    def __init__(self, dataset, embodiment: a15.Embodiment, work_dir: Path, settings: TrainSettings,
                 vqa=None, log=print, grounding=None):
        if len(dataset) == 0:
            raise ValueError("the training dataset is empty")
        self.dataset, self.embodiment, self.s = dataset, embodiment, settings
        self.vqa = vqa if vqa is not None else []  # any sequence: a list, or a lazily rendered set
        self.grounding = grounding if grounding is not None else []
        self.work = Path(work_dir)
        self.work.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.skips = SkipLog()
        self.csv = loop.CsvLog(self.work / "losses.csv")
        self.chunk = a15.POLICY_CONFIG_DEFAULTS["chunk_size"]
        self.policy: a15.A15Policy | None = None
        self.video: VideoGenerator | None = None
        self.fast: FastReference | None = None
        self.latent_cache: dict = {}

    # ---------------------------------------------------------------- data
    def robot_sample(self, index: int) -> dict | None:
        """dataset[index] after the checks; a bad one is counted (reason, first message) and None."""
        try:
            sample = self.dataset[index]
            check_robot_sample(sample, self.embodiment.cameras, self.embodiment.state_dim,
                               self.embodiment.action_dim, self.chunk)
            return sample
        except BadSample as err:
            reason = str(err).split(": ", 1)[-1].split(" (")[0].split(" at ")[0]
            self.skips.skip(reason, str(err))
            return None

    def draw(self, gen: torch.Generator, count: int) -> list[dict]:
        out, tries = [], 0
        while len(out) < count:
            tries += 1
            if tries > 50 * count:
                raise RuntimeError(f"no usable samples: {self.skips.report()}")
            sample = self.robot_sample(int(torch.randint(len(self.dataset), (1,), generator=gen)))
            if sample is not None:
                out.append(sample)
        return out

    def batch_samples(self, gen: torch.Generator, size: int) -> list[dict]:
        n_vqa = min(self.s.vqa_per_batch, size - 1) if self.vqa else 0
        robot = self.draw(gen, size - n_vqa)
        vqa = [self.vqa[int(torch.randint(len(self.vqa), (1,), generator=gen))] for _ in range(n_vqa)]
        return robot + vqa

    # ---------------------------------------------------------------- setup
    def prepare(self) -> None:
        """Stats and FAST from the data, the task tokenizer, the network and the video generator."""
        s, emb = self.s, self.embodiment
        picked = [x for x in (self.robot_sample(i) for i in evenly(len(self.dataset), s.stats_samples)) if x]
        if not picked:
            raise RuntimeError(f"no usable samples for the stats: {self.skips.report()}")
        stats = {emb.robot: state_action_stats(picked, emb.state_dim, emb.action_dim, emb.action_delta)}
        # The VQA texts from evenly spaced samples (a lazily rendered set is not rendered whole).
        questions = [self.vqa[i] for i in evenly(len(self.vqa), s.stats_samples)]
        texts = sorted({x["task"] for x in picked} | {x.get("subtask") or "" for x in picked}
                       | {q.get("question", q.get("task", "")) for q in questions}
                       | {q.get("answer", "") for q in questions})
        corpus = assets.task_corpus(texts + list(s.single_token_words) * 50, s.seed)
        assets.train_text_tokenizer(corpus, self.work / "tokenizer", s.size.vocab)
        assets.check_single_tokens(self.work / "tokenizer", s.single_token_words)
        self.video = load_generator(s.wan_dir) if s.wan_dir else tiny_generator(s.seed)
        self.policy = assets.build_policy(s.size, self.work / "tokenizer", self.work / "vlm", emb, stats,
                                          self.video.dim, s.seed)
        chunks = [Batcher(self.policy, None).normalized_actions(x).astype(np.float64) for x in picked]
        self.fast = FastReference.fit(chunks, scale=s.fast_scale, vocab_size=s.fast_vocab)
        self.fast.save_pretrained(self.work / "fast")
        lengths = [len(self.fast.encode(c)) for c in chunks[:200]]
        self.log(f"data: {len(self.dataset)} samples, stats/FAST from {len(picked)}; FAST ids per chunk "
                 f"mean {np.mean(lengths):.1f} max {max(lengths)}; {self.skips.report()}")
        self.batcher = Batcher(self.policy, self.fast, s.subtask_prob, s.seed, s.inference_prefix)
        if s.stage2.bf16 or s.stage1.bf16:
            self.log("bf16 autocast on")

    # ---------------------------------------------------------------- stages
    def stage0(self) -> None:
        """The Wan transformer learns the episodes' future frames (teacher-forced from frame 0),
        conditioned on a throw-away task embedding; then the generator is frozen."""
        gen = self.video
        if self.s.wan_dir is not None or self.s.stage0.steps == 0:
            gen.freeze()
            return
        gen.vae.requires_grad_(False)
        ctx = TaskContext(len(self.batcher.tokenizer), gen.transformer.config.text_dim, 16)
        gen.transformer.train()

        def loss_fn(step, g):
            samples = [x for x in self.draw(g, self.s.stage0.batch_size) if x.get("video") is not None]
            if not samples:
                raise RuntimeError("stage 0 needs samples with a 'video' clip")
            clips = torch.stack([torch.from_numpy(np.asarray(x["video"])).permute(0, 3, 1, 2).float() / 255
                                 for x in samples])
            ids = [self.batcher.tokenizer(x["task"], add_special_tokens=False)["input_ids"] for x in samples]
            context = gen.transformer.condition_embedder.text_embedder(ctx(ids))
            loss = video_flow_loss(gen, gen.encode(clips), context, g)  # context already embedded
            return {"total": loss, "video": loss}

        params = [p for p in list(gen.transformer.parameters()) + list(ctx.parameters())]
        loop.run("stage0", 0, params, {"transformer": gen.transformer, "context": ctx}, loss_fn, self.s.stage0,
                 self.s.seed, self.work / "checkpoints", self.csv, lambda: sum(self.skips.counts.values()))
        gen.freeze()

    def latents(self, batch) -> torch.Tensor:
        """VAE latents of the batch's clips, cached per (episode, frame): the VAE is frozen."""
        if any(k[0] is None for k in batch.video_keys):  # unnamed samples: nothing to cache by
            return self.video.encode(batch.video)
        todo = [i for i, k in enumerate(batch.video_keys) if k not in self.latent_cache]
        if todo:
            fresh = self.video.encode(batch.video[todo])
            for j, i in enumerate(todo):
                self.latent_cache[batch.video_keys[i]] = fresh[j]
        return torch.stack([self.latent_cache[k] for k in batch.video_keys])

    def grounding_stage(self) -> list[dict]:
        """CE on batches of `grounding` samples only (VQA, and robot prompts labelled with their
        subtask alone: no actions, no expert), the vision tower frozen when `freeze_vision`; nothing
        to do without samples or steps."""
        schedule = self.s.grounding
        if not len(self.grounding) or schedule.steps == 0:
            return []
        net = self.policy.net
        net.model.learnable_tokens.requires_grad_(False)
        self._vision_trainable()

        def loss_fn(step, g):
            picks = torch.randint(len(self.grounding), (schedule.batch_size,), generator=g).tolist()
            batch = self.batcher.make([self.grounding[i] for i in picks], g)
            return compute_losses(self.policy, batch, 1, weights=self.s.weights, generator=g)

        return self._train_policy("grounding", 1, net.vlm.parameters(), loss_fn, schedule)

    def policy_stage(self, stage: int) -> list[dict]:
        schedule = self.s.stage1 if stage == 1 else self.s.stage2
        self.batcher.subtask_prob = self.s.stage1_subtask_prob if stage == 1 else self.s.subtask_prob
        net = self.policy.net
        net.model.learnable_tokens.requires_grad_(not self.policy.config["freeze_learnable_tokens"])
        self._vision_trainable()
        if stage == 2 and self.s.freeze_vlm_stage2:
            net.vlm.requires_grad_(False)

        def loss_fn(step, g):
            batch = self.batcher.make(self.batch_samples(g, schedule.batch_size), g)
            latents = self.latents(batch) if (stage >= 2 and batch.video is not None) else None
            return compute_losses(self.policy, batch, stage, self.video, latents, self.s.weights, g)

        return self._train_policy(f"stage{stage}", stage, net.parameters(), loss_fn, schedule)

    def _vision_trainable(self) -> None:
        """The vision tower trains unless `freeze_vision`; its merger also with `train_vision_merger`."""
        visual = self.policy.net.vlm.model.visual
        visual.requires_grad_(not self.s.freeze_vision)
        if self.s.train_vision_merger:
            visual.merger.requires_grad_(True)

    def _train_policy(self, name: str, stage: int, parameters, loss_fn, schedule: loop.Schedule) -> list[dict]:
        """`loop.run` over those of `parameters` that require grad, the policy in train mode, then
        back in eval mode."""
        net = self.policy.net
        net.train()
        params = [p for p in parameters if p.requires_grad]
        rows = loop.run(name, stage, params, {"policy": net}, loss_fn, schedule, self.s.seed,
                        self.work / "checkpoints", self.csv, lambda: sum(self.skips.counts.values()))
        net.eval()
        return rows

    def run_all(self) -> dict:
        times = {}
        t = time.perf_counter()
        self.prepare()
        times["prepare_s"] = time.perf_counter() - t
        for name, fn in (("stage0", self.stage0), ("grounding", self.grounding_stage),
                         ("stage1", lambda: self.policy_stage(1)),
                         ("stage2", lambda: self.policy_stage(2))):
            t = time.perf_counter()
            fn()
            times[f"{name}_s"] = time.perf_counter() - t
        self.csv.close()
        loop.loss_curve_png(self.work / "losses.csv", self.work / "losses.png")
        self.log(self.skips.report())
        (self.work / "skipped.json").write_text(json.dumps({"counts": dict(self.skips.counts),
                                                            "first": self.skips.first}, indent=2) + "\n")
        return times

    # ---------------------------------------------------------------- export
    def export(self, out_dir: Path, mcap_toml: str | None = None) -> None:
        """The official layout (config.json, model.safetensors, stats.json, vlm/) + embodiment.toml
        (with the `[mcap]` map when given) + the FAST tokenizer the labels used (fast/)."""
        out_dir = Path(out_dir)
        tmp = out_dir.with_name(out_dir.name + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        a15.export_bundle(self.policy, tmp)
        if mcap_toml:
            with (tmp / "embodiment.toml").open("a") as f:
                f.write("\n" + mcap_toml.strip() + "\n")
        shutil.copytree(self.work / "fast", tmp / "fast")
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)

