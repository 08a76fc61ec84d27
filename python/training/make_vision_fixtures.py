"""Runs the vision fixture generator (`python -m internvla_training fixtures vision`).

Kept at this path for the docs and crates/*/tests comments that name it; the code is
`internvla_training.fixtures.vision`.
"""

from internvla_training.fixtures.vision import main

if __name__ == "__main__":
    main()
