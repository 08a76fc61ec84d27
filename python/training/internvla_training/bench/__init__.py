"""PyTorch baselines the Rust benchmarks measure in the same run; each prints one JSON line.

- `core_ops`: GEMM, gated delta rule, GDN and attention layers (crates/model/benches/core_ops.rs).
- `vision_tower`: the 2B-shaped vision tower (crates/model/benches/vision_tower.rs).
- `control_step`: a full A1.5-2B control step in PyTorch eager (crates/runtime/benches/control_step.rs).

The Rust side runs them through the wrappers python/training/bench_{baselines,vision_baseline,
policy_baseline}.py; `python -m internvla_training.bench.<module>` is the same.
"""
