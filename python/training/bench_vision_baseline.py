"""The PyTorch baseline of the vision-tower benchmark.

Kept at this path for crates/model/benches/vision_tower.rs, which runs it by path; the code is
`internvla_training.bench.vision_tower`.
"""

from internvla_training.bench.vision_tower import main

if __name__ == "__main__":
    main()
