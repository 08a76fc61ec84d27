"""Runs the tokenization fixture generator (`python -m internvla_training fixtures tokenize`).

Kept at this path for tests/fixtures/tokenize/README.md and the crates/*/tests comments that name
it; the code is `internvla_training.fixtures.tokenize`.
"""

from internvla_training.fixtures.tokenize import main

if __name__ == "__main__":
    main()
