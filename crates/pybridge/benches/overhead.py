"""What the Python module adds on top of the Rust call: wall time of `Policy.infer` seen from Python
minus the runtime's own `header["timings_ms"]["total"]`, in µs, on a fixture bundle with 2 views of
224×224 uint8 — plus the copies each image goes through between numpy and the model.

    python crates/pybridge/benches/overhead.py [--bundle DIR] [-n 50] [--size 224]

Run it with the Python that has `internvla` installed (`pip install ./crates/pybridge`; a release build,
INTERNVLA_PIP_PROFILE=release in scripts/test-pybridge.sh, for numbers a user would see). The
overhead covers reading the arguments (dict, images, state, noise), releasing and re-taking the GIL,
and building the result (two numpy arrays that take over the Rust buffers, the header dict through a
JSON round trip); the model's own preprocessing is inside `total`.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import internvla

BUNDLE = Path(__file__).resolve().parents[3] / "tests" / "fixtures" / "policy" / "tiny_a15_bf16"

# Read off crates/pybridge/src/arrays.rs (`rgb_image` → `values`) and policy.rs (`observation`):
COPIES = {
    "C-contiguous uint8": (1, "readonly().as_slice() then .to_vec() into the RgbImage's Vec<u8>"),
    "non-contiguous uint8": (2, "numpy.ascontiguousarray (numpy's strided copy), then .to_vec() into the "
                                "Vec<u8>"),
    "Fortran-ordered uint8": (2, "as non-contiguous: numpy puts it in C order first, then .to_vec()"),
}
AFTER = ("the Observation borrows that RgbImage (no further byte copy); the model's preprocessing then "
         "converts it to float (RgbImage::to_float, inside timings_ms) — a conversion, not a copy")


def measure(policy, images, state, task, n: int) -> list[float]:
    """Per call: wall µs − header total µs."""
    over = []
    for k in range(n):
        t0 = time.perf_counter()
        chunk = policy.infer(images, state, task, seed=k)
        wall = time.perf_counter() - t0
        over.append(wall * 1e6 - chunk.header["timings_ms"]["total"] * 1e3)
    return over


def read_us(policy, images, state, task, n: int = 200) -> float:
    """Best µs of a call refused after its arguments were read (images copied, state and noise checked)
    and before the model runs: `noise=` and `seed=` together."""
    noise = np.zeros((policy.horizon, 32), np.float32)
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        try:
            policy.infer(images, state, task, noise=noise, seed=0)
        except internvla.InputError:
            pass
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def summary(values: list[float]) -> str:
    q = sorted(values)
    return (f"best {q[0]:8.1f} µs   median {statistics.median(q):8.1f} µs   "
            f"p90 {q[int(0.9 * (len(q) - 1))]:8.1f} µs")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=BUNDLE)
    p.add_argument("-n", type=int, default=50, help="calls per measurement (best of N is reported)")
    p.add_argument("--size", type=int, default=224, help="square view size in pixels")
    args = p.parse_args()

    policy = internvla.Policy.load(args.bundle)
    cameras = policy.cameras[:2]
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 256, (args.size, args.size, 3), dtype=np.uint8) for c in cameras}
    strided = {}
    for c, img in images.items():
        wide = np.zeros((args.size, 2 * args.size, 3), np.uint8)
        wide[:, ::2] = img
        strided[c] = wide[:, ::2]
        assert not strided[c].flags.c_contiguous
    state = np.zeros(policy.state_dim, np.float32)
    task = "pick up the cube"
    for _ in range(3):  # warm up: allocator, caches, thread pool
        policy.infer(images, state, task, seed=0)

    chunk = policy.infer(images, state, task, seed=0)

    print(f"internvla {internvla.__version__} ({internvla._native.__file__})")
    print(f"bundle {args.bundle.name}: {len(cameras)} views of {args.size}×{args.size}×3 uint8 "
          f"({args.size * args.size * 3 / 1024:.0f} KiB each), state {policy.state_dim}, "
          f"model total ≈ {chunk.header['timings_ms']['total']:.1f} ms; N = {args.n}")
    print("overhead = wall time of Policy.infer in Python − header timings_ms.total:")
    print(f"  contiguous views      {summary(measure(policy, images, state, task, args.n))}")
    print(f"  non-contiguous views  {summary(measure(policy, strided, state, task, args.n))}")
    print(f"  of which reading the arguments ≈ {read_us(policy, images, state, task):.1f} µs contiguous, "
          f"{read_us(policy, strided, state, task):.1f} µs non-contiguous (best of a call refused right after")
    print("    reading them: noise= and seed= both); the header dict is built in Rust")
    print("copies of each image between numpy and the model (crates/pybridge/src/arrays.rs):")
    for layout, (count, how) in COPIES.items():
        print(f"  {layout:<22} {count} cop{'y' if count == 1 else 'ies'}: {how}")
    print(f"  then {AFTER}")
    print("results: actions / actions_model are numpy arrays that own the Rust Vec<f32> (no copy)")


if __name__ == "__main__":
    main()
