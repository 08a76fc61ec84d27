"""Runs the Qwen3.5 fixture generator (`python -m internvla_training fixtures qwen35`).

Kept at this path for the docs and crates/*/tests comments that name it; the code is
`internvla_training.fixtures.qwen35`.
"""

from internvla_training.fixtures.qwen35 import main

if __name__ == "__main__":
    main()
