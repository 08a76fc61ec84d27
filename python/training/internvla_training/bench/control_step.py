"""PyTorch-eager baseline of one full InternVLA-A1.5-2B control step on CPU, for the Rust policy
benchmark (run in the same session, on the same machine).

    python -m internvla_training.bench.control_step [--threads 2] [--repeats 3] [--seed 0] [--check]
        [--dtype float32|bfloat16]
    (crates/runtime/benches/control_step.rs runs it as python/training/bench_policy_baseline.py)

The network is `a15.PolicyNet` at the real shapes (spec/official_model.md §1.2, §1.4, §2.2):
- VLM text: hidden 2048, FFN 6144, 24 layers [L,L,L,F]x6, attention 8 q / 2 kv heads x 256,
  rotary 0.25 (64 dims), rope_theta 1e7, mrope [11,11,10] interleaved; GDN 16 k / 16 v heads x 128,
  conv 4; tied embedding of 250368 rows (248320 resized for the 2048 action tokens, §1.3).
- Vision: depth 24, hidden 1024, FFN 4096, 16 heads, patch 16, temporal 2, merge 2, out 2048,
  2304 position embeddings, gelu_pytorch_tanh.
- Expert: hidden 1024, FFN 3072, the VLM's layer types and heads; heads of §2.2 (wan_dim 3072).
f32 everywhere (or, with --dtype bfloat16, every parameter and activation in bf16: oneDNN runs the bf16
matmuls, on AMX where the CPU has it), eager attention (as the official standard backend),
transformers' pure-PyTorch GDN.

Weights: the module tree is built on the `meta` device, materialised with `to_empty` (uninitialised
memory, no duplicate copy; lm_head re-tied to the embedding), then every parameter is filled in place
(`Tensor.normal_` / `uniform_`, no temporaries) in chunks of 16M elements, each from a torch.Generator
seeded by (--seed, parameter index, chunk index), so the weights do not depend on --threads.
Linears N(0, 1/fan_in) so activations stay O(1); the other rules as `qwen35_tiny.randomize_parameters`
/ `a15.randomize` (zero-centred RMSNorms N(0, 0.1), gated norms 1 + N(0, 0.1), LayerNorms
1 + N / N(0, 0.1), depthwise conv N(0, 0.3), A_log = log U(0.01, 16), dt_bias = 1 + N(0, 0.5),
embedding N(0, 2), learnable tokens N(0, 2), heads with InitScales gains, merger output x3).
Rotary inv_freq buffers are recomputed (exact f32).

Inputs: two seeded random 224x224 uint8 RGB views (cam_high, cam_left_wrist), a 14-dim aloha state
(14 -> 32 reorder, generated mean_std stats), "pick up the red cube and place it in the bowl",
control mode joint, seeded noise [50, 32]. Tokenizer and chat template come from
tests/fixtures/policy/tiny_a15_bf16/vlm/; the preprocessor config is the released one (shortest_edge
65536, longest_edge 16777216, patch 16, merge 2, temporal 2, mean = std = 0.5), so each view becomes
256x256 -> grid [1, 16, 16] -> 64 LLM tokens. (The tiny tokenizer has a small vocabulary, so the text
part of the prompt tokenizes longer than with the real Qwen tokenizer; the prompt length is printed.)

Stages (best over --repeats runs after one excluded warm-up run, ms):
  preprocess  A15Policy.prepare: resize-with-pad, Qwen3-VL image chain, state normalisation and bins,
              chat template + tokenisation, mRoPE positions
  vision      vlm.model.get_image_features (the 24-block tower + merger, both views)
  prefix      vlm.model over the prompt with the image features scattered in (embedding lookup, the
              24-layer text stack), keeping the 6 full-attention K/V from the cache
  step_0..9   A15Policy.velocity (official standard path: foresight tokens recomputed every step,
              100-token suffix through the expert, eager joint softmax over [prefix K/V ; own]) plus
              the Euler update x += dt * v, t accumulated in f32
  post        A15Policy.postprocess (un-reorder, unnormalise, delta -> absolute, gripper clip)
  total       wall time of one whole run (preprocess .. post), best run
Prints one JSON line on stdout at the end; everything else goes to stderr. Construction takes
~20-35 s and the f32 weights 10.0 GiB (peak RSS ~11.3 GB). --check additionally runs
`A15Policy.run_prefix` / `velocity` once (untimed) and asserts the split vision/prefix path used here
gives bit-identical prefix K/V, image features and first velocity.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from transformers import AutoTokenizer
from transformers.cache_utils import DynamicCache
from transformers.models.qwen3_5 import modeling_qwen3_5 as qwen35

from internvla_ref.prompt import NUM_ACTION_TOKENS, ensure_action_tokens

from .. import a15, qwen35_tiny
from ..environment import FIXTURES
from ..fixtures.policy import random_feature_stats

TOKENIZER_DIR = FIXTURES / "policy" / "tiny_a15_bf16" / "vlm"
L, F = a15.LINEAR, a15.FULL
OFFICIAL_VOCAB = 248320
EMBED_ROWS = 250368
WAN_DIM = 3072
TASK = "pick up the red cube and place it in the bowl"
STEPS = 10

TEXT = dict(
    vocab_size=EMBED_ROWS,  # the tensor row count after the action-token resize (§1.3)
    hidden_size=2048, intermediate_size=6144, num_hidden_layers=24, layer_types=[L, L, L, F] * 6,
    num_attention_heads=8, num_key_value_heads=2, head_dim=256,
    linear_num_key_heads=16, linear_num_value_heads=16, linear_key_head_dim=128, linear_value_head_dim=128,
    linear_conv_kernel_dim=4, rms_norm_eps=1e-6, hidden_act="silu", tie_word_embeddings=True,
    max_position_embeddings=262144,
    rope_parameters=dict(rope_type="default", rope_theta=10_000_000.0, partial_rotary_factor=0.25,
                         mrope_section=[11, 11, 10], mrope_interleaved=True),
)
VISION = dict(depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16, in_channels=3, patch_size=16,
              temporal_patch_size=2, spatial_merge_size=2, out_hidden_size=2048, num_position_embeddings=2304,
              hidden_act="gelu_pytorch_tanh")
RELEASED_PROCESSOR = dict(size={"shortest_edge": 65536, "longest_edge": 16777216}, patch_size=16,
                          temporal_patch_size=2, merge_size=2, image_mean=[0.5, 0.5, 0.5], image_std=[0.5, 0.5, 0.5])
REORDER = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]


def log(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


# ------------------------------------------------------------------------------------------ assets

def make_policy_config(vlm_dir: Path) -> dict:
    tok = AutoTokenizer.from_pretrained(str(vlm_dir))
    action_min = ensure_action_tokens(tok)
    action_max = action_min + NUM_ACTION_TOKENS - 1
    rows = a15.resized_vocab(len(tok), action_max, OFFICIAL_VOCAB)
    assert rows == EMBED_ROWS, rows
    cfg = dict(a15.POLICY_CONFIG_DEFAULTS)
    cfg.update({
        "dtype": "float32", "action_token_min": action_min, "action_token_max": action_max,
        "input_features": {"observation.state": {"type": "STATE", "shape": [14]},
                           **{f"observation.images.image{i}": {"type": "VISUAL", "shape": [3, 224, 224]}
                              for i in range(2)}},
    })
    return cfg


def make_stats(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    state = random_feature_stats(rng, (-0.6, 0.6), (0.15, 0.9), 14)
    action = random_feature_stats(rng, (-0.05, 0.05), (0.05, 0.3), 14)
    for g in (6, 13):  # grippers
        state["mean"][g], state["std"][g] = 0.45, 0.3
        action["mean"][g], action["std"][g] = 0.5, 0.35
    return {"aloha": {"observation.state": state, "action": action}}


def make_embodiment() -> a15.Embodiment:
    return a15.Embodiment(
        name="aloha_bench", robot="aloha", control_mode="joint", normalization="mean_std",
        cameras=["cam_high", "cam_left_wrist", "cam_right_wrist"],
        state_features=["observation.state"], state_reorder=REORDER,
        action_features=["action"], action_reorder=REORDER,
        action_delta=[True] * 6 + [False] + [True] * 6 + [False], action_gripper=[6, 13], clip_to_stats=False)


# ----------------------------------------------------------------------------------------- weights

CHUNK = 1 << 24  # elements per independently seeded fill task


@torch.no_grad()
def fill_parameters(net: a15.PolicyNet, seed: int, scales: a15.InitScales, workers: int) -> int:
    """Fills every parameter in place (rules in the module docstring). Each parameter is cut into
    chunks of CHUNK elements, each drawn from its own generator seeded by (seed, parameter index,
    chunk index), so the values do not depend on `workers` (torch's RNG fills run single-threaded;
    the chunks run on a thread pool, torch releases the GIL). Returns the number of parameters
    filled (tied ones once)."""
    m = net.model
    vlm_text = net.vlm.model.language_model
    heads = {m.action_in_proj: scales.head_weight_gain, m.action_out_proj: scales.action_out_gain,
             m.action_time_mlp_in: scales.head_weight_gain, m.action_time_mlp_out: scales.time_mlp_out_gain,
             m.learnable_tokens_in_proj: scales.head_weight_gain, m.learnable_to_wan_proj: scales.head_weight_gain}
    final_norms = {vlm_text.norm: scales.vlm_final_norm, net.expert.norm: (1.0, qwen35_tiny.ZERO_CENTERED_NORM_STD)}

    def normal(mean, std):
        return lambda t, g: t.normal_(mean, std, generator=g)

    def log_uniform(lo, hi):
        return lambda t, g: t.uniform_(lo, hi, generator=g).log_()

    jobs = []  # (parameter, fill)
    done: set[int] = set()
    for module_name, module in net.named_modules():
        for pname, p in module.named_parameters(recurse=False):
            if id(p) in done:
                continue
            if isinstance(module, qwen35.Qwen3_5GatedDeltaNet) and pname == "A_log":
                fill = log_uniform(*qwen35_tiny.A_RANGE)
            elif isinstance(module, qwen35.Qwen3_5GatedDeltaNet) and pname == "dt_bias":
                fill = normal(1.0, qwen35_tiny.DT_BIAS_STD)
            elif module in final_norms:
                mean, std = final_norms[module]
                fill = normal(mean - 1.0, std)
            elif isinstance(module, qwen35.Qwen3_5RMSNorm):  # zero-centred: multiplies by (1 + w)
                fill = normal(0.0, qwen35_tiny.ZERO_CENTERED_NORM_STD)
            elif isinstance(module, qwen35.Qwen3_5RMSNormGated):
                fill = normal(1.0, qwen35_tiny.GATED_NORM_STD)
            elif isinstance(module, nn.LayerNorm):
                fill = normal(1.0 if pname == "weight" else 0.0, qwen35_tiny.LAYER_NORM_STD)
            elif isinstance(module, nn.Embedding) and module_name.endswith("embed_tokens"):
                fill = normal(0.0, scales.embed_std)
            elif isinstance(module, nn.Embedding):  # vision position table
                fill = normal(0.0, qwen35_tiny.LINEAR_STD)
            elif isinstance(module, nn.Conv1d):  # depthwise GDN conv taps
                fill = normal(0.0, qwen35_tiny.CONV1D_STD)
            elif isinstance(module, (nn.Linear, nn.Conv3d)) and pname == "weight":
                fill = normal(0.0, heads.get(module, 1.0) / math.sqrt(p[0].numel()))  # gain / sqrt(fan_in)
            elif isinstance(module, (nn.Linear, nn.Conv3d)) and pname == "bias":
                fill = normal(0.0, scales.head_bias_std if module in heads else 0.02)
            elif module is m and pname == "learnable_tokens":
                fill = normal(0.0, scales.learnable_tokens_std)
            else:
                raise TypeError(f"no fill rule for {module_name}.{pname} ({type(module).__name__})")
            done.add(id(p))
            jobs.append((p, fill))
    missing = [n for n, p in net.named_parameters() if id(p) not in done]
    assert not missing, missing

    tasks = []
    for index, (p, fill) in enumerate(jobs):
        assert p.is_contiguous()
        flat = p.view(-1)
        for c, start in enumerate(range(0, flat.numel(), CHUNK)):
            tasks.append((flat[start:start + CHUNK], fill, (seed * 1_000_003 + index) * 4099 + c))
    tasks.sort(key=lambda task: -task[0].numel())

    def run(task):
        view, fill, chunk_seed = task
        with torch.no_grad():  # grad mode is thread-local
            fill(view, torch.Generator().manual_seed(chunk_seed))

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        list(pool.map(run, tasks))
    merger_out = net.vlm.model.visual.merger.linear_fc2
    merger_out.weight.mul_(scales.vision_out_gain)
    merger_out.bias.mul_(scales.vision_out_gain)
    return sum(p.numel() for p, _ in jobs)


def build_policy(seed: int, vlm_dir: Path, workers: int, dtype: torch.dtype = torch.float32) -> a15.A15Policy:
    # the tiny fixture's tokenizer, the released preprocessor config, the VLM config at the 2B shapes
    vlm_cfg_dict = a15.write_vlm_assets(TEXT, VISION, RELEASED_PROCESSOR, vlm_dir, TOKENIZER_DIR)
    policy_cfg = make_policy_config(vlm_dir)
    t0 = time.perf_counter()
    with torch.device("meta"):
        net = a15.build_net(policy_cfg, vlm_cfg_dict, EMBED_ROWS, WAN_DIM)
    t1 = time.perf_counter()
    net.to_empty(device="cpu")
    # bf16: cast the (uninitialised) storage before the fill, so no f32 copy is ever made
    net.to(dtype)
    # to_empty replaces each parameter per owning module, which unties lm_head from embed_tokens:
    # tie them again (the head is never run; this only avoids a second 2 GB table).
    embed = net.vlm.model.language_model.embed_tokens
    net.vlm.lm_head.weight = embed.weight
    with torch.no_grad():
        net.model._wan_grid_sizes.copy_(torch.tensor([2, 7, 7]))
    n = fill_parameters(net, seed, a15.InitScales(), workers)
    t2 = time.perf_counter()
    buffers = [name for name, _ in net.named_buffers()]
    unexpected = [b for b in buffers if not (b.endswith("inv_freq") or b.endswith("_wan_grid_sizes"))]
    assert not unexpected, unexpected  # every other buffer would be uninitialised memory
    stats = make_stats(seed + 1)
    policy = a15.A15Policy(net, policy_cfg, vlm_cfg_dict, make_embodiment(), stats, vlm_dir, rotary="exact")
    t3 = time.perf_counter()
    assert net.vlm.lm_head.weight is embed.weight
    assert embed.weight.shape == (EMBED_ROWS, TEXT["hidden_size"]), embed.weight.shape
    by_part = {
        "vlm_text": sum(p.numel() for p in net.vlm.model.language_model.parameters()),
        "vision": sum(p.numel() for p in net.vlm.model.visual.parameters()),
        "expert": sum(p.numel() for p in net.expert.parameters()),
    }
    by_part["heads"] = n - sum(by_part.values())
    log(f"params: {n / 1e9:.4f}B ({', '.join(f'{k} {v / 1e6:.1f}M' for k, v in by_part.items())}), "
        f"{n * dtype.itemsize / 2**30:.2f} GiB {dtype}")
    log(f"construction: meta build {t1 - t0:.2f} s, to_empty + seeded fill {t2 - t1:.2f} s, "
        f"policy/processor/rotary {t3 - t2:.2f} s; total {t3 - t0:.2f} s; peak RSS {peak_rss_mb():.0f} MB")
    return policy


# -------------------------------------------------------------------------------------------- inputs

def make_inputs(policy: a15.A15Policy, seed: int) -> tuple[a15.Observation, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    views = {cam: torch.randint(0, 256, (224, 224, 3), generator=g, dtype=torch.uint8).numpy()
             for cam in ("cam_high", "cam_left_wrist")}
    st = policy.state_stats
    z = np.clip(np.random.default_rng(seed).normal(0.0, 1.0, 14), -2.5, 2.5).astype(np.float32)
    state = (st["mean"] + z * st["std"]).astype(np.float32)
    noise = torch.randn((policy.config["chunk_size"], policy.config["max_action_dim"]), generator=g)
    return a15.Observation(views=views, state=state, task=TASK), noise


# ----------------------------------------------------------------------------------------- one step

def run_prefix_stack(policy: a15.A15Policy, pre: a15.Prepared, vision) -> a15.Prefix:
    """The text stack over the prompt with precomputed image features (what `A15Policy.run_prefix`
    does after its own `get_image_features` call, without running the tower a second time)."""
    vlm = policy.net.vlm
    text_cfg = vlm.config.text_config
    cache = DynamicCache(config=text_cfg)
    vlm.model(input_ids=pre.input_ids, mm_encoder_outputs={"image": vision}, image_grid_thw=pre.image_grid_thw,
              mm_token_type_ids=pre.mm_token_type_ids, position_ids=pre.positions, past_key_values=cache,
              use_cache=True)
    kv = {i: (cache.layers[i].keys.clone(), cache.layers[i].values.clone())
          for i, kind in enumerate(text_cfg.layer_types) if kind == F}
    features = torch.cat(vision.pooler_output, dim=0)
    return a15.Prefix(kv=kv, max_position=pre.positions.amax(dim=-1), length=pre.input_ids.shape[1],
                      image_features=features, gdn_cache={})


def control_step(policy: a15.A15Policy, obs: a15.Observation, noise: torch.Tensor,
                 dtype: torch.dtype = torch.float32) -> tuple[dict, dict]:
    times_ms: dict[str, float] = {}
    clock = time.perf_counter
    start = clock()

    t0 = clock()
    pre = policy.prepare(obs)
    times_ms["preprocess"] = (clock() - t0) * 1e3

    t0 = clock()
    pixel_values = pre.pixel_values.to(dtype)
    vision = policy.net.vlm.model.get_image_features(pixel_values, pre.image_grid_thw, return_dict=True)
    times_ms["vision"] = (clock() - t0) * 1e3

    t0 = clock()
    prefix = run_prefix_stack(policy, pre, vision)
    times_ms["prefix"] = (clock() - t0) * 1e3

    times, dt = a15.schedule_times("accumulated", policy.config["num_inference_steps"])
    x = noise.to(dtype)[None]
    velocities = []
    for k, t in enumerate(times):
        t0 = clock()
        v = policy.velocity(prefix, x, t)
        x = x + dt.to(dtype) * v
        times_ms[f"step_{k}"] = (clock() - t0) * 1e3
        velocities.append(v)

    t0 = clock()
    actions = policy.postprocess(x[0].float().numpy(), pre.state)
    times_ms["post"] = (clock() - t0) * 1e3
    times_ms["total"] = (clock() - start) * 1e3
    return times_ms, {"pre": pre, "prefix": prefix, "velocities": velocities, "actions_model": x[0],
                      "actions": actions}


def check_against_reference(policy: a15.A15Policy, obs: a15.Observation, noise: torch.Tensor, out: dict) -> None:
    """--check: the split vision/prefix path equals `A15Policy.run_prefix` (K/V bit-exact) and the
    first velocity equals `A15Policy.velocity` on the reference prefix."""
    ref = policy.run_prefix(out["pre"])
    worst = 0.0
    for i, (k, v) in ref.kv.items():
        kb, vb = out["prefix"].kv[i]
        worst = max(worst, float((k - kb).abs().max()), float((v - vb).abs().max()))
    feat = float((ref.image_features - out["prefix"].image_features).abs().max())
    times, _ = a15.schedule_times("accumulated", STEPS)
    v0 = policy.velocity(ref, noise[None], times[0])
    dv = float((v0 - out["velocities"][0]).abs().max())
    log(f"check: |K/V - run_prefix| max {worst:.3g}, |image features| max {feat:.3g}, |velocity_0| max {dv:.3g}")
    assert worst == 0.0 and feat == 0.0 and dv == 0.0, (worst, feat, dv)


@torch.inference_mode()
def measure(policy: a15.A15Policy, obs: a15.Observation, noise: torch.Tensor, repeats: int,
            check: bool, dtype: torch.dtype = torch.float32) -> tuple[list[dict], int]:
    """One warm-up run (checked, excluded) and `repeats` timed runs. Returns (timed runs, prompt length)."""
    runs = []
    prompt_len = -1
    for r in range(repeats + 1):
        times_ms, out = control_step(policy, obs, noise, dtype)
        label = "warm-up" if r == 0 else f"run {r}/{repeats}"
        steps = [times_ms[f"step_{k}"] for k in range(STEPS)]
        log(f"{label}: preprocess {times_ms['preprocess']:.1f}, vision {times_ms['vision']:.1f}, "
            f"prefix {times_ms['prefix']:.1f}, steps {' '.join(f'{s:.0f}' for s in steps)} "
            f"(sum {sum(steps):.0f}), post {times_ms['post']:.2f}, total {times_ms['total']:.0f} ms; "
            f"peak RSS {peak_rss_mb():.0f} MB")
        if r > 0:
            runs.append(times_ms)
            continue
        pre = out["pre"]
        grid = pre.image_grid_thw.tolist()
        n_img = int((pre.input_ids == policy.net.vlm.config.image_token_id).sum())
        prompt_len = int(pre.input_ids.shape[1])
        log(f"prompt length {prompt_len} (image tokens {n_img}, grids {grid}, pixel_values "
            f"{list(pre.pixel_values.shape)}), state bins {pre.state_bins.tolist()}")
        assert grid == [[1, 16, 16], [1, 16, 16]] and n_img == 128, (grid, n_img)
        assert int(pre.input_ids.max()) < EMBED_ROWS
        am = out["actions_model"].float()
        vmax = max(float(v.float().abs().max()) for v in out["velocities"])
        log(f"finite: actions_model |max| {float(am.abs().max()):.3g}, velocity |max| {vmax:.3g}, "
            f"actions [{out['actions'].shape[0]}, {out['actions'].shape[1]}]")
        assert torch.isfinite(am).all() and np.isfinite(out["actions"]).all()
        if check and dtype == torch.float32:
            check_against_reference(policy, obs, noise, out)
    return runs, prompt_len


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs after one excluded warm-up run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", action="store_true", help="also compare against A15Policy.run_prefix (untimed)")
    ap.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32",
                    help="parameters and activations (bfloat16: oneDNN bf16 matmuls)")
    args = ap.parse_args(argv)
    assert args.repeats >= 1
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    log(f"torch {torch.__version__}, threads {torch.get_num_threads()}, repeats {args.repeats} (+1 warm-up), "
        f"{args.dtype}")

    with tempfile.TemporaryDirectory(prefix="a15_bench_vlm_") as tmp:
        policy = build_policy(args.seed, Path(tmp), args.threads, dtype)
        policy.net.requires_grad_(False)
        obs, noise = make_inputs(policy, args.seed + 2)
        runs, prompt_len = measure(policy, obs, noise, args.repeats, args.check, dtype)

    stages = ["preprocess", "vision", "prefix"] + [f"step_{k}" for k in range(STEPS)] + ["post", "total"]
    best = {s: round(min(run[s] for run in runs), 3) for s in stages}
    # The state and stats go back too, so the Rust side renders the same state bins (and the same
    # prompt length) as this run.
    print(json.dumps({"threads": args.threads, "repeats": args.repeats, "prompt_len": prompt_len, "dtype": args.dtype,
                      "stages_ms": best, "peak_rss_mb": round(peak_rss_mb(), 1),
                      "torch": torch.__version__, "state": [float(x) for x in obs.state],
                      "stats": policy.stats}), flush=True)


if __name__ == "__main__":
    main()
