"""The trainer (issue 11) on a tiny synthetic batch: each loss term goes down under a few AdamW steps;
the batch built from cached image-processor outputs equals the Qwen3-VL processor's; a resumed run
takes exactly the step an uninterrupted run takes; the Wan loading path reads a diffusers directory
with the real Wan2.2-TI2V-5B config keys; bad samples give a clear error or are counted by reason;
an exported bundle loads in Rust (`validate`, through `internvla`) with actions ≤ 1e-4 from PyTorch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from internvla_ref.fast import FastReference
from internvla_training import a15
from internvla_training.train import assets, loop, losses, synthetic, video
from internvla_training.train.samples import Batcher, BadSample, SkipLog, check_robot_sample, state_action_stats
from internvla_training.train.trainer import Trainer, TrainSettings

L, F = a15.LINEAR, a15.FULL
SIZE = assets.ModelSize(hidden=32, intermediate=64, layer_types=(L, F), head_dim=16, linear_k_dim=8, linear_v_dim=8,
                        vision_hidden=32, expert_hidden=32, expert_intermediate=64, vocab=400)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("train")
    data = synthetic.samples(6, seed=3)
    emb = synthetic.embodiment()
    stats = {emb.robot: state_action_stats(data, 3, 3, emb.action_delta)}
    texts = [s["task"] for s in data] + [s["subtask"] for s in data] + ["what colour?", "red"]
    assets.train_text_tokenizer(assets.task_corpus(texts, 0), root / "tok", SIZE.vocab)
    gen = video.tiny_generator(0)
    policy = assets.build_policy(SIZE, root / "tok", root / "vlm", emb, stats, gen.dim, seed=0)
    chunks = [Batcher(policy, None).normalized_actions(s).astype(np.float64) for s in data]
    fast = FastReference.fit(chunks, scale=10, vocab_size=512)
    vqa = {"images": data[0]["images"], "task": "what colour?", "answer": "red", "episode": "vqa_0", "frame": 0}
    batcher = Batcher(policy, fast, subtask_prob=0.5, seed=0)
    batch = batcher.make(data[:3] + [vqa])
    return {"root": root, "data": data, "emb": emb, "policy": policy, "gen": gen.freeze(), "batcher": batcher,
            "batch": batch, "fast": fast}


def test_batch_layout_matches_the_processor(setup):
    """Ids, pixels, grids and mm types equal Qwen3VLProcessor's on the same texts and views; the
    expert's anchor is the token before the first FAST token; labels start at the assistant turn."""
    b, data = setup["batch"], setup["data"]
    proc = setup["policy"].processor
    batcher = Batcher(setup["policy"], setup["fast"], subtask_prob=1.0)  # no random draw between the two
    texts = [batcher._texts(s, 2)[0] for s in data[:3]]
    ref = proc(text=texts, images=[v for s in data[:3] for v in batcher._views(s)], do_rescale=False,
               return_tensors="pt", padding=True)
    mine = batcher.make(data[:3])
    n = ref["input_ids"].shape[1]
    assert torch.equal(mine.input_ids[:, :n], ref["input_ids"])
    assert torch.equal(mine.mm_token_type_ids[:, :n].to(ref["mm_token_type_ids"].dtype), ref["mm_token_type_ids"])
    assert torch.equal(mine.pixel_values, ref["pixel_values"]) and torch.equal(mine.image_grid_thw,
                                                                                ref["image_grid_thw"])
    lo = setup["policy"].action_token_min
    for row in range(3):
        first = int(b.fast_start[row])
        assert lo <= int(b.input_ids[row, first]) and int(b.input_ids[row, first - 1]) < lo
        assert (b.labels[row, :first] == -100).sum() >= first - 40  # at most the subtask text is labelled
        assert (b.labels[row, first:] != -100).any()
    assert int(b.fast_start[3]) == -1 and not bool(b.robot[3]) and (b.labels[3] != -100).any(), "VQA answer"


def test_each_loss_goes_down(setup):
    """CE (stage 1), flow matching and video (stage 2) each drop over 12 AdamW steps on one batch
    with the step's noise fixed."""
    policy, gen, batch = setup["policy"], setup["gen"], setup["batch"]
    latents = gen.encode(batch.video)
    before = {k: v.detach().clone() for k, v in policy.net.state_dict().items()}
    policy.net.train()
    params = [p for p in policy.net.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=3e-3)
    history = []
    for _ in range(12):
        out = losses.compute_losses(policy, batch, 2, gen, latents, generator=torch.Generator().manual_seed(5))
        opt.zero_grad()
        out["total"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        history.append({k: float(v.detach()) for k, v in out.items()})
    policy.net.load_state_dict(before)
    policy.net.eval()
    for key in ("ce", "flow", "video"):
        first, last = history[0][key], history[-1][key]
        assert last < 0.9 * first, f"{key}: {first:.4f} → {last:.4f}"
    assert not any(p.requires_grad for p in gen.transformer.parameters()), "the video generator is frozen"


def test_frozen_generator_gets_no_gradient_and_flow_ignores_fast(setup):
    """Gradients of the flow loss do not depend on the FAST tokens: the expert never sees them."""
    policy, batch = setup["policy"], setup["batch"]
    other = batch.input_ids.clone()
    lo = policy.action_token_min
    for row in range(3):
        first = int(batch.fast_start[row])
        span = other[row, first:] >= lo
        other[row, first:][span] = lo + (other[row, first:][span] - lo + 7) % 512
    g = lambda: torch.Generator().manual_seed(9)  # noqa: E731
    with torch.no_grad():
        a = losses.compute_losses(policy, batch, 2, generator=g())["flow"]
        import dataclasses
        b = losses.compute_losses(policy, dataclasses.replace(batch, input_ids=other), 2, generator=g())["flow"]
    assert float(a) == float(b)


def test_inference_prefix_trains_the_expert_on_the_eval_prompt(setup):
    """`inference_prefix`: a robot row's prompt is the eval prompt (the same ids as
    `prompt.eval_prompt`) and its expert prefix ends there even when the assistant turn carries the
    subtask: the flow loss is the same with or without the subtask. The official layout (the
    default) lets the expert read the subtask up to the first FAST token."""
    from internvla_ref import prompt
    policy, fast, data = setup["policy"], setup["fast"], setup["data"][:3]
    with_sub = Batcher(policy, fast, subtask_prob=1.0, inference_prefix=True).make(data)
    without = Batcher(policy, fast, subtask_prob=0.0, inference_prefix=True).make(data)
    official = Batcher(policy, fast, subtask_prob=1.0).make(data)
    assert torch.equal(official.expert_end, official.fast_start)
    assert torch.equal(with_sub.expert_end, without.expert_end) and bool((with_sub.expert_end < with_sub.fast_start).all())
    assert torch.equal(without.expert_end, without.fast_start)
    user = prompt.user_text("x", None)
    assert user.endswith("Output: " + prompt.EVAL_OUTPUT)
    for row in range(3):
        end = int(with_sub.expert_end[row])
        text = setup["policy"].processor.tokenizer.decode(with_sub.input_ids[row, :end])
        assert "Output: " + prompt.EVAL_OUTPUT in text and text.endswith("<think>\n\n</think>\n\n"), text[-80:]
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    with torch.no_grad():
        flow = {name: float(losses.compute_losses(policy, b, 2, generator=g())["flow"])
                for name, b in (("with_sub", with_sub), ("without", without), ("official", official))}
    assert flow["with_sub"] == flow["without"] != flow["official"], flow


def test_place_label_samples_label_the_subtask_of_a_robot_prompt(setup):
    """A robot sample without actions (data.SimPlaceDataset's kind) is the robot prompt with its
    subtask labelled alone: no FAST span, no flow target; with `inference_prefix` its prompt is
    the eval prompt, as for the robot rows."""
    from internvla_ref import prompt
    from internvla_training.data import Interleaved, SimPlaceDataset, SimVqaDataset
    places = SimPlaceDataset(10, seed=2, blocks=(2, 3))
    s = places[3]
    assert "actions" not in s and s["task"].startswith("reach the ") and s["state"].shape == (2,)
    colour = s["task"].removeprefix("reach the ").removesuffix(" block")
    assert [f"{r}{c}" for k, c, r in s["blocks"] if k == colour] == [s["subtask"]]
    both = Interleaved(SimVqaDataset(10, seed=1), places)
    assert len(both) == 20 and "answer" in both[0] and both[7]["subtask"] == places[3]["subtask"]
    policy, fast, data = setup["policy"], setup["fast"], setup["data"]
    sample = dict(data[0])
    del sample["actions"]
    for inference_prefix, output in ((False, "<SubTask>"), (True, prompt.EVAL_OUTPUT)):
        b = Batcher(policy, fast, subtask_prob=1.0, inference_prefix=inference_prefix).make([sample, data[1]])
        assert not bool(b.robot[0]) and bool(b.robot[1]) and int(b.fast_start[0]) == -1 == int(b.expert_end[0])
        tok = policy.processor.tokenizer
        labelled = tok.decode(b.labels[0][b.labels[0] != -100])
        assert labelled.startswith(sample["subtask"]) and "<robot_action_" not in labelled, labelled
        assert f"Output: {output}" in tok.decode(b.input_ids[0])


def test_an_unlabelled_subtask_stays_in_the_text(setup):
    """"label_subtask": False keeps the subtask in the assistant turn (the same ids) but labels the
    FAST tokens only, so the generation prompt's last position is never trained to predict a FAST
    token; the flow target and the expert's prefix do not change."""
    policy, fast, data = setup["policy"], setup["fast"], setup["data"][:2]
    quiet = [dict(s, label_subtask=False) for s in data]
    batcher = Batcher(policy, fast, subtask_prob=1.0, inference_prefix=True)
    labelled, unlabelled = batcher.make(data), batcher.make(quiet)
    assert torch.equal(labelled.input_ids, unlabelled.input_ids)
    assert torch.equal(labelled.expert_end, unlabelled.expert_end) and torch.equal(labelled.actions, unlabelled.actions)
    tok = policy.processor.tokenizer
    for row in range(2):
        first = int(unlabelled.fast_start[row])
        assert bool((unlabelled.labels[row, :first] == -100).all()) and int(unlabelled.labels[row, first]) >= 0
        assert tok.decode(labelled.labels[row][labelled.labels[row] != -100]).startswith(data[row]["subtask"])


def test_frozen_vision_can_train_its_merger(setup):
    """`freeze_vision` freezes the whole tower; with `train_vision_merger` its merger trains too."""
    import types
    visual = setup["policy"].net.vlm.model.visual
    for merger in (False, True):
        fake = types.SimpleNamespace(policy=setup["policy"],
                                     s=TrainSettings(freeze_vision=True, train_vision_merger=merger))
        Trainer._vision_trainable(fake)
        assert all(p.requires_grad == merger for p in visual.merger.parameters())
        assert not any(p.requires_grad for p in visual.patch_embed.parameters())
    visual.requires_grad_(True)


def test_single_token_words_are_checked(setup, tmp_path):
    """The trainer's tokenizer check: a word of the corpus stays one token; a split one is named."""
    corpus = assets.task_corpus(["reach the red block"] + ["farleft", "nearright"] * 50, 0)
    assets.train_text_tokenizer(corpus, tmp_path / "tok", 400)
    assets.check_single_tokens(tmp_path / "tok", ("farleft", "nearright"))
    with pytest.raises(ValueError, match="'zebrafish'"):
        assets.check_single_tokens(tmp_path / "tok", ("farleft", "zebrafish"))


def test_flow_samples_average_more_draws_of_the_same_objective(setup):
    """flow_samples = K: the flow MSE over K noisy copies of each robot row, which share the row's
    prefix: the mean of the per-copy losses (copy k of row r at k·R + r), the same drawn (t, ε)
    as one K-times-larger single-draw batch; the video term uses the foresight outputs once."""
    import dataclasses
    policy, batch = setup["policy"], setup["batch"]
    weights = losses.LossWeights(flow_samples=3)
    with torch.no_grad():
        three = losses.compute_losses(policy, batch, 2, weights=weights, generator=torch.Generator().manual_seed(4))
        rows = torch.nonzero(batch.robot)[:, 0].repeat(3)
        _, prefix = losses.prefix_forward(policy, batch)
        g = torch.Generator().manual_seed(4)
        t = losses.sample_time(len(rows), policy.config, g)
        a = batch.actions[rows]
        noise = torch.randn(a.shape, generator=g, dtype=a.dtype)
        x_t = t.view(-1, 1, 1) * noise + (1 - t.view(-1, 1, 1)) * a
        cols = torch.arange(batch.input_ids.shape[1])[None, :]
        blocked = (cols >= batch.fast_start[rows][:, None]) | (batch.attention_mask[rows] == 0)
        v, _ = policy.suffix_forward(losses._select_prefix(prefix, rows), x_t, t, prefix_blocked=blocked)
        per_copy = ((v - (noise - a)) ** 2).mean(dim=(1, 2))
    assert math.isclose(float(three["flow"]), float(per_copy.mean()), rel_tol=1e-5)
    assert len(set(np.round(per_copy.numpy(), 6))) == len(rows), "each copy draws its own (t, ε)"
    with pytest.raises(ValueError, match="flow_samples 0"):
        losses.compute_losses(policy, batch, 2, weights=dataclasses.replace(weights, flow_samples=0))


def test_resume_gives_the_same_next_step(setup, tmp_path):
    policy, batcher, data = setup["policy"], setup["batcher"], setup["data"]
    start = {k: v.detach().clone() for k, v in policy.net.state_dict().items()}
    sched = loop.Schedule(steps=3, lr=1e-3, warmup=1, batch_size=2, checkpoint_every=100)

    def loss_fn(step, g):
        idx = torch.randint(len(data), (2,), generator=g).tolist()
        return losses.compute_losses(policy, batcher.make([data[i] for i in idx], g), 2, generator=g)

    def run(ckpt, stop_at=None):
        ckpt.mkdir(exist_ok=True)
        log = loop.CsvLog(ckpt / "log.csv")
        rows = loop.run("s", 2, [p for p in policy.net.parameters() if p.requires_grad], {"p": policy.net}, loss_fn,
                        sched, 0, ckpt, log, stop_at=stop_at)
        log.close()
        return rows

    policy.net.load_state_dict(start)
    straight = run(tmp_path / "a")
    end_straight = {k: v.clone() for k, v in policy.net.state_dict().items()}
    policy.net.load_state_dict(start)
    first = run(tmp_path / "b", stop_at=2)
    policy.net.load_state_dict(start)  # a fresh process: the weights come from the checkpoint
    resumed = run(tmp_path / "b")
    assert [r["step"] for r in first] == [1, 2] and [r["step"] for r in resumed] == [3]
    assert resumed[0]["total"] == straight[2]["total"] and resumed[0]["lr"] == straight[2]["lr"]
    end_resumed = {k: v.clone() for k, v in policy.net.state_dict().items()}
    assert all(torch.equal(end_resumed[k], end_straight[k]) for k in end_straight), "resumed end state differs"
    policy.net.load_state_dict(start)


def test_wan_loading_path_with_real_config_keys(tmp_path):
    """A diffusers directory in the Wan2.2-TI2V-5B-Diffusers layout (transformer/, vae/) whose
    config.json files carry the real key set, at tiny values: load_generator reads it, frozen, and
    its video loss runs with a context of the transformer's width."""
    from diffusers import AutoencoderKLWan, WanTransformer3DModel
    t_cfg = dict(video.TINY_TRANSFORMER)
    v_cfg = dict(video.WAN22_TI2V_5B_VAE, base_dim=8, decoder_base_dim=8, z_dim=4, in_channels=12,
                 out_channels=12, patch_size=2, latents_mean=[0.1] * 4, latents_std=[2.0] * 4,
                 scale_factor_spatial=16)
    assert set(t_cfg) == set(video.WAN22_TI2V_5B_TRANSFORMER) and set(v_cfg) == set(video.WAN22_TI2V_5B_VAE)
    torch.manual_seed(0)
    WanTransformer3DModel(**video._init_kwargs(t_cfg)).save_pretrained(str(tmp_path / "transformer"))
    AutoencoderKLWan(**video._init_kwargs(v_cfg)).save_pretrained(str(tmp_path / "vae"))
    for sub, cfg in (("transformer", t_cfg), ("vae", v_cfg)):
        written = json.loads((tmp_path / sub / "config.json").read_text())
        assert {k for k in cfg if not k.startswith("_")} <= set(written), sub
    gen = video.load_generator(tmp_path, frame_size=64)
    assert not any(p.requires_grad for p in gen.transformer.parameters())
    assert gen.vae.config.latents_std == [2.0] * 4 and gen.dim == t_cfg["num_attention_heads"] * t_cfg[
        "attention_head_dim"]
    latents = gen.encode(torch.rand(1, 5, 3, 64, 64))
    assert latents.shape == (1, 4, 2, 4, 4), latents.shape  # /16 spatially with the 5B's patchified VAE
    context = torch.randn(1, 50, gen.dim, requires_grad=True)
    video.video_flow_loss(gen, latents, context, torch.Generator().manual_seed(0)).backward()
    assert context.grad is not None and float(context.grad.abs().sum()) > 0
    with pytest.raises(FileNotFoundError, match="vae/config.json"):
        (tmp_path / "vae" / "config.json").unlink()
        video.load_generator(tmp_path)


def test_bad_samples(setup, tmp_path):
    emb, data = setup["emb"], setup["data"]
    nan = dict(data[0], actions=data[0]["actions"].copy(), episode="ep7", frame=4)
    nan["actions"][3, 1] = np.nan
    with pytest.raises(BadSample,
                       match=r"episode ep7 frame 4: actions has non-finite values \(first at step 3, dim 1\)"):
        check_robot_sample(nan, emb.cameras, 3, 3, 50)
    wide = dict(data[0], actions=np.zeros((50, 4), np.float32), episode="ep8")
    with pytest.raises(BadSample, match=r"episode ep8 frame 0: actions has shape \[50, 4\], expected \[50, 3\]"):
        check_robot_sample(wide, emb.cameras, 3, 3, 50)
    state = dict(data[0], state=np.array([0.0, np.inf, 0.0], np.float32), episode="ep9")
    with pytest.raises(BadSample, match=r"episode ep9 frame 0: state has non-finite values at \[1\]"):
        check_robot_sample(state, emb.cameras, 3, 3, 50)
    # in training, bad samples are skipped, counted by reason and written to skipped.json
    trainer = Trainer([nan, wide, *data[1:4]], emb, tmp_path, TrainSettings(size=SIZE))
    drawn = trainer.draw(torch.Generator().manual_seed(0), 12)
    assert len(drawn) == 12 and all(s["episode"] not in ("ep7", "ep8") for s in drawn)
    assert trainer.skips.counts["actions has non-finite values"] >= 1
    assert trainer.skips.counts["actions has shape [50, 4], expected [50, 3]"] >= 1
    assert "ep7" in trainer.skips.report()
    with pytest.raises(ValueError, match="empty"):
        Trainer([], emb, tmp_path, TrainSettings(size=SIZE))
    only_bad = Trainer([nan], emb, tmp_path / "bad", TrainSettings(size=SIZE))
    with pytest.raises(RuntimeError, match="no usable samples.*non-finite"):
        only_bad.prepare()
    assert isinstance(SkipLog().report(), str)


def rust_module_or_skip():
    try:
        import internvla  # noqa: F401
    except ImportError as e:
        import os
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true: the Rust module `internvla` is not installed ({e})", pytrace=False)
        pytest.skip(f"the Rust module `internvla` is not installed ({e})")


def test_export_loads_in_rust_with_matching_actions(setup, tmp_path):
    """A short stage-2 run exported in the official layout; `validate` (Rust through `internvla` vs
    the PyTorch reference on the bundle as loaded from disk) passes at 1e-4 on every tap, the prompt
    ids included. The config's max_state_dim is 3, not the official 32: the runtime must pad the
    state to the config's width (it once padded to 32 whatever the config said)."""
    rust_module_or_skip()
    s = TrainSettings(size=dataclasses.replace(SIZE, max_state_dim=3))
    for sched in (s.stage0, s.stage1, s.stage2):
        sched.steps, sched.batch_size, sched.warmup = 2, 2, 1
    trainer = Trainer(setup["data"], setup["emb"], tmp_path / "work", s)
    trainer.run_all()
    bundle = tmp_path / "bundle"
    trainer.export(bundle)
    assert json.loads((bundle / "config.json").read_text())["type"] == "internvla_a1_5"
    assert (tmp_path / "work" / "losses.png").is_file() and (tmp_path / "work" / "losses.csv").is_file()
    sample = setup["data"][0]
    args = ["--bundle", str(bundle), "--task", sample["task"], "--seed", "3", "--json", str(tmp_path / "r.json"),
            "--state", ",".join(repr(float(x)) for x in sample["state"])]
    for cam, img in sample["images"].items():
        Image.fromarray(img).save(tmp_path / f"{cam}.png")
        args += ["--image", f"{cam}={tmp_path / f'{cam}.png'}"]
    result = subprocess.run([sys.executable, "-m", "internvla_training", "validate", *args], capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    worst = max(r["max_abs_diff"] for r in report["taps"] if not r["exact"])
    assert worst <= 1e-4 and math.isfinite(worst)


def test_lazy_vqa_set_is_not_cached_and_frozen_vision_stays_put(setup, tmp_path):
    """A lazily rendered VQA set (many fresh scenes, `cacheable=False`) trains without being rendered
    whole and leaves no pixels in the batcher's cache; with `freeze_vision` the vision tower's
    weights do not move in stages 1 and 2 while the LM's do."""
    from internvla_training.data import SimVqaDataset

    class Counted(SimVqaDataset):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.rendered = 0

        def __getitem__(self, i):
            self.rendered += 1
            return super().__getitem__(i)

    vqa = Counted(10**6, seed=0, cacheable=False)
    s = TrainSettings(size=SIZE, freeze_vision=True, stats_samples=4, vqa_per_batch=1)
    for sched in (s.stage0, s.stage1, s.stage2):
        sched.steps, sched.batch_size, sched.warmup = 2, 2, 1
    trainer = Trainer(setup["data"], setup["emb"], tmp_path / "work", s, vqa=vqa, log=lambda *_: None)
    trainer.prepare()
    assert vqa.rendered == 4  # the tokenizer corpus reads stats_samples of them, not all 10^6
    net = trainer.policy.net
    vision = {k: v.clone() for k, v in net.vlm.model.visual.state_dict().items()}
    lm = {k: v.clone() for k, v in net.vlm.model.language_model.state_dict().items()}
    trainer.policy_stage(1)
    trainer.policy_stage(2)
    assert vqa.rendered == 4 + 4  # one VQA sample per batch, 2 steps per stage
    assert all(k[0] is not None for k in trainer.batcher.pixel_cache)  # no VQA scene cached
    assert all(torch.equal(v, net.vlm.model.visual.state_dict()[k]) for k, v in vision.items())
    assert any(not torch.equal(v, net.vlm.model.language_model.state_dict()[k]) for k, v in lm.items())


def test_freeze_vlm_stage2_trains_only_the_expert_side(setup, tmp_path):
    """`freeze_vlm_stage2`: stage 2 leaves every VLM weight (language model, tower, lm_head) as stage
    1 left it and moves the expert; stage 1 still trains the VLM."""
    s = TrainSettings(size=SIZE, stats_samples=4, freeze_vlm_stage2=True, inference_prefix=True,
                      subtask_prob=1.0)
    for sched in (s.stage0, s.stage1, s.stage2):
        sched.steps, sched.batch_size, sched.warmup = 2, 2, 1
    trainer = Trainer(setup["data"], setup["emb"], tmp_path / "work", s, log=lambda *_: None)
    trainer.prepare()
    net = trainer.policy.net
    start = {k: v.clone() for k, v in net.state_dict().items()}
    trainer.policy_stage(1)
    after1 = {k: v.clone() for k, v in net.state_dict().items()}
    trainer.policy_stage(2)
    after2 = net.state_dict()
    vlm = {k for k in start if k.startswith("model.qwen3_5_with_expert.qwen3_5.")}
    assert vlm and any(not torch.equal(start[k], after1[k]) for k in vlm), "stage 1 trains the VLM"
    assert all(torch.equal(after1[k], after2[k]) for k in vlm), "stage 2 leaves the VLM as it was"
    assert any(not torch.equal(after1[k], after2[k]) for k in start if "action_expert" in k)


def test_grounding_stage_trains_the_vlm_on_vqa_alone(setup, tmp_path):
    """The grounding stage draws only its VQA samples (no robot sample, whose check would count a
    skip), moves the VLM's language model and leaves the expert and the frozen vision tower as
    they were; with no samples it does nothing."""
    from internvla_training.data import SimVqaDataset
    s = TrainSettings(size=SIZE, freeze_vision=True, stats_samples=4)
    s.grounding.steps, s.grounding.batch_size, s.grounding.warmup = 2, 2, 1
    grounding = SimVqaDataset(1000, seed=5, blocks=(1, 3), ask="where is", cacheable=False)
    trainer = Trainer(setup["data"], setup["emb"], tmp_path / "work", s, log=lambda *_: None, grounding=grounding)
    trainer.prepare()
    net = trainer.policy.net
    before = {k: v.clone() for k, v in net.state_dict().items()}
    rows = trainer.grounding_stage()
    assert [r["step"] for r in rows] == [1, 2] and all(math.isfinite(r["ce"]) for r in rows)
    after = net.state_dict()
    moved = {k for k, v in before.items() if not torch.equal(v, after[k])}
    assert any(".language_model." in k for k in moved)
    assert not any("action_expert" in k or ".visual." in k for k in moved), sorted(moved)[:5]
    assert Trainer(setup["data"], setup["emb"], tmp_path / "w2", s, log=lambda *_: None).grounding_stage() == []


def test_grounding_probe_of_the_demo_bundle():
    """`train.grounding --bundle`: the demo bundle's VLM, loaded from disk, answers fresh "where is
    the X block?" scenes per block count, the robot prompt on trained and held-out bindings, and
    "where is" about the held-out scenes' named block; each a fraction of the scenes asked."""
    from internvla_training.environment import REPO_ROOT
    from internvla_training.train.grounding import bundle_accuracy
    acc = bundle_accuracy(REPO_ROOT / "examples" / "demo", scenes=4)
    assert set(acc) == {"1-1 blocks", "2-3 blocks", "robot prompt, train bindings", "robot prompt, heldout bindings",
                        "where is, heldout bindings"}
    assert all(v in (0.0, 0.25, 0.5, 0.75, 1.0) for v in acc.values()), acc


def test_demo_layer_pattern():
    from internvla_training.train.demo import layer_pattern
    assert layer_pattern("lfLF") == (L, F, L, F)
    for bad in ("", "LFX"):
        with pytest.raises(SystemExit, match="--layers"):
            layer_pattern(bad)


def test_resize_with_pad_same_size_is_the_bilinear_result():
    """A view already at the model's size skips the interpolation: bilinear with align_corners=False
    at scale 1 samples the source pixels exactly, so the copy is bit-identical."""
    from internvla_training.a15.processing import bilinear, resize_with_pad
    img = torch.rand(3, 224, 224)
    np.testing.assert_array_equal(resize_with_pad(img).numpy(), bilinear(img, (224, 224)).clamp(0, 1).numpy())


def test_demo_size_overrides():
    from internvla_training.train.demo import set_size
    size = assets.ModelSize()
    set_size(size, "hidden=128")
    assert size.hidden == 128
    set_size(size, "initializer_range=0.125")
    assert size.initializer_range == 0.125
    for bad in ("hidden", "hidden=x", "hidden=1.5", "initializer_range=x", "layer_types=2", "nope=3"):
        with pytest.raises(SystemExit, match="--size"):
            set_size(size, bad)


def test_sincos_position_table():
    """The vision tower's initial position table: [side², dim], rows in the first half of the
    channels and columns in the second, entries in [-1, 1], every grid cell distinct."""
    table = assets.sincos_position_table(16, 48)
    assert table.shape == (256, 48) and table.abs().max() <= 1.0
    grid = table.view(16, 16, 48)
    torch.testing.assert_close(grid[:, 0, :24], grid[:, 7, :24])  # the row half ignores the column
    torch.testing.assert_close(grid[0, :, 24:], grid[9, :, 24:])  # and the column half the row
    assert torch.cdist(table, table).add(torch.eye(256) * 10).min() > 0.05
    assert assets.sincos_position_table(4, 6)[:, 4:].abs().sum() == 0  # spare channels stay zero
    with pytest.raises(ValueError):
        assets.sincos_position_table(4, 3)
