"""The A1.5 trainer (issue 11): stage 0 (the frozen video generator's own training), stage 1 (CE over
FAST and subtask/VQA labels), stage 2 (CE + α·video + β·flow matching), export in the official layout.

- `samples`: training samples → `Batch` in the official training layout; bad-input checks; stats.
- `losses`: the three losses on `A15Policy`'s inference code paths.
- `video`: the Wan transformer + VAE (diffusers), the tiny generator, the video flow loss.
- `assets`: the task tokenizer, the tiny model configs, a fresh policy.
- `loop`: AdamW, warm-up + cosine, clipping, bf16 autocast, resumable checkpoints, CSV + PNG.
- `trainer`: the stages end to end; `cli`: `python -m internvla_training train`.
"""
