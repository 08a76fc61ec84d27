"""Baselines for the Rust core-ops benchmark, measured in the same run on the same machine
(crates/model/benches/core_ops.rs runs this as python/training/bench_baselines.py).

Prints one JSON object {case: best_seconds}. Cases (names shared with crates/model/benches):
  gemm_numpy_M_K_N / gemm_torch_M_K_N : x[M,K] @ W[N,K]^T in f32 (numpy/OpenBLAS, torch/MKL)
  gdn_kernel_T      : transformers' torch_chunk_gated_delta_rule (the fallback without fla),
                      16 heads, Dk = Dv = 128
  gdn_layer_T       : transformers' Qwen3_5GatedDeltaNet at Qwen3.5-2B shapes (hidden 2048)
  attn_layer_T      : transformers' Qwen3_5Attention (sdpa, causal) at 2B shapes
Best of --repeats runs after one warm-up, torch and BLAS limited to --threads (set before numpy
and torch are imported, which is why they are imported in `main`).
"""
import argparse
import json
import os
import sys
import time


def best_of(fn, repeats):
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def text_config(hidden=2048):
    from transformers import Qwen3_5TextConfig

    cfg = Qwen3_5TextConfig(
        vocab_size=1024, hidden_size=hidden, intermediate_size=6144, num_hidden_layers=4,
        num_attention_heads=8, num_key_value_heads=2, head_dim=256,
        linear_num_key_heads=16, linear_num_value_heads=16, linear_key_head_dim=128, linear_value_head_dim=128,
        linear_conv_kernel_dim=4, rope_parameters={"rope_type": "default", "rope_theta": 1e7, "partial_rotary_factor": 0.25,
                                                   "mrope_section": [11, 11, 10], "mrope_interleaved": True},
    )
    cfg._attn_implementation = "sdpa"
    return cfg


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--gemm", action="append", default=[], help="M,K,N")
    ap.add_argument("--gdn-kernel", action="append", type=int, default=[])
    ap.add_argument("--gdn-layer", action="append", type=int, default=[])
    ap.add_argument("--attn-layer", action="append", type=int, default=[])
    args = ap.parse_args(argv)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.threads)
    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    out = {}
    for spec in args.gemm:
        m, k, n = (int(v) for v in spec.split(","))
        x = np.random.default_rng(0).standard_normal((m, k), dtype=np.float32)
        w = np.random.default_rng(1).standard_normal((n, k), dtype=np.float32)
        out[f"gemm_numpy_{m}_{k}_{n}"] = best_of(lambda: x @ w.T, args.repeats)
        xt, wt = torch.from_numpy(x), torch.from_numpy(w)
        with torch.no_grad():
            out[f"gemm_torch_{m}_{k}_{n}"] = best_of(lambda: torch.nn.functional.linear(xt, wt), args.repeats)
    from transformers.models.qwen3_5 import modeling_qwen3_5 as hf

    for t in args.gdn_kernel:
        q, k = torch.randn(1, t, 16, 128), torch.randn(1, t, 16, 128)
        v = torch.randn(1, t, 16, 128)
        g = -torch.rand(1, t, 16) * 2
        beta = torch.rand(1, t, 16)
        with torch.no_grad():
            out[f"gdn_kernel_{t}"] = best_of(
                lambda: hf.torch_chunk_gated_delta_rule(q, k, v, g, beta, use_qk_l2norm_in_kernel=True, output_final_state=True),
                args.repeats,
            )
    cfg = text_config()
    for t in args.gdn_layer:
        layer = hf.Qwen3_5GatedDeltaNet(cfg, 0).eval()
        x = torch.randn(1, t, cfg.hidden_size)
        with torch.no_grad():
            out[f"gdn_layer_{t}"] = best_of(lambda: layer(x), args.repeats)
    for t in args.attn_layer:
        layer = hf.Qwen3_5Attention(cfg, 3).eval()
        rope = hf.Qwen3_5TextRotaryEmbedding(cfg)
        x = torch.randn(1, t, cfg.hidden_size)
        pos = torch.arange(t)[None].expand(3, 1, t)
        with torch.no_grad():
            cos, sin = rope(x, pos)
            out[f"attn_layer_{t}"] = best_of(lambda: layer(x, (cos, sin), None), args.repeats)
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
