"""PyTorch baseline for the vision-tower benchmark (crates/model/benches/vision_tower.rs runs this as
python/training/bench_vision_baseline.py), measured in the same run: transformers 5.23.0's
Qwen3_5VisionModel at the Qwen3.5-2B tower shape (depth 24, hidden 1024, 16 heads, MLP 4096, out 2048,
patch 16) on two 256x256 views (grids 1x16x16 each), f32, sdpa attention, torch limited to --threads.
Prints one JSON object {case: best_seconds}.
"""
import argparse
import json
import time

import torch
from transformers.models.qwen3_5.configuration_qwen3_5 import Qwen3_5VisionConfig
from transformers.models.qwen3_5.modeling_qwen3_5 import Qwen3_5VisionModel


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--views", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    cfg = Qwen3_5VisionConfig(depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16, patch_size=16,
                              temporal_patch_size=2, spatial_merge_size=2, out_hidden_size=2048,
                              num_position_embeddings=2304)
    cfg._attn_implementation = "sdpa"
    model = Qwen3_5VisionModel(cfg).eval()
    grid = torch.tensor([[1, 16, 16]] * a.views)
    pixels = torch.randn(256 * a.views, 3 * 2 * 16 * 16)
    with torch.no_grad():
        model(pixels, grid_thw=grid)
        best = float("inf")
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            model(pixels, grid_thw=grid)
            best = min(best, time.perf_counter() - t0)
    print(json.dumps({f"vision_tower_{a.views}x256": best}))


if __name__ == "__main__":
    main()
