"""Runs the A1.5 policy fixture generator (`python -m internvla_training fixtures policy`).

Kept at this path for the docs and crates/*/tests comments that name it; the code is
`internvla_training.fixtures.policy`.
"""

from internvla_training.fixtures.policy import main

if __name__ == "__main__":
    main()
