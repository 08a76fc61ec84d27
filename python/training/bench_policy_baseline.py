"""The PyTorch-eager baseline of the A1.5-2B control-step benchmark.

Kept at this path for crates/runtime/benches/control_step.rs, which runs it by path; the code is
`internvla_training.bench.control_step`.
"""

from internvla_training.bench.control_step import main

if __name__ == "__main__":
    main()
