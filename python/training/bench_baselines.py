"""The PyTorch / numpy baselines of the core-ops benchmark.

Kept at this path for crates/model/benches/core_ops.rs, which runs it by path; the code is
`internvla_training.bench.core_ops`.
"""

from internvla_training.bench.core_ops import main

if __name__ == "__main__":
    main()
