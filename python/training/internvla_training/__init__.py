"""InternVLA training-side Python: the PyTorch references the Rust runtime is checked against, the
golden-fixture generators and the benchmark baselines. The trainer CLI will live here too
(`python -m internvla_training SUBCOMMAND`, see __main__.py).

- `a15`: the A1.5 policy reference (network, input/output chain, bundle layout, float64 twin).
- `qwen35_tiny`: tiny random Qwen3.5 checkpoints and the transformers reference computations.
- `environment`: the pinned versions (requirements.txt), deterministic torch, repository paths.
- `fixtures`: the generators of tests/fixtures/{tokenize,qwen35,vision,policy}.
- `bench`: PyTorch baselines measured by the Rust benchmarks in the same run.

The tokenization reference is the sibling package `internvla_ref`.
"""
