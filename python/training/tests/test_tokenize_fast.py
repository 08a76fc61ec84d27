"""`internvla fast` (Rust) against the Python FAST reference on a freshly generated set.

The committed vectors are checked by `cargo test`; here a new set is drawn with numpy's RNG (so it
shares nothing with the vectors' generator), encoded and decoded by the CLI and by
internvla_ref.fast, and compared: identical ids, decodes within 1e-9. `fast fit` output must load
in Python `tokenizers` / transformers and behave as the reference fit.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from internvla_ref.fast import FastReference
from internvla_training.environment import FIXTURES, REPO_ROOT

FAST_DIR = FIXTURES / "tokenize" / "fast_tiny"
BIN = os.environ.get("INTERNVLA_BIN", str(REPO_ROOT / "target" / "debug" / "internvla"))

pytestmark = pytest.mark.skipif(not Path(BIN).exists(), reason=f"internvla binary not built ({BIN})")


def run(*args, check=True):
    proc = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"internvla {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def ref() -> FastReference:
    return FastReference.from_pretrained(FAST_DIR)


def smooth_chunks(rng, n, horizon, dim):
    steps = rng.normal(0, 0.05, size=(n, horizon, dim)).cumsum(axis=1)
    return (steps + rng.uniform(-0.7, 0.7, size=(n, 1, dim))).astype(np.float32)


def fresh_set(horizon, dim, seed):
    rng = np.random.default_rng(seed)
    parts = [
        smooth_chunks(rng, 150, horizon, dim),
        rng.uniform(-1, 1, size=(20, horizon, dim)).astype(np.float32),
        np.zeros((5, horizon, dim), np.float32),
        (rng.uniform(-1, 1, size=(10, horizon, dim)) * rng.choice([30.0, 150.0, 500.0])).astype(np.float32),
        -rng.uniform(5, 80, size=(10, horizon, dim)).astype(np.float32),
    ]
    return np.concatenate(parts)


@pytest.mark.parametrize("shape,seed", [((50, 32), 101), ((10, 7), 202)])
def test_encode_decode_match_reference(tmp_path, ref, shape, seed):
    chunks = fresh_set(*shape, seed)
    np.save(tmp_path / "a.npy", chunks)
    run("fast", "encode", "--tokenizer", FAST_DIR, "--actions", tmp_path / "a.npy", "--out", tmp_path / "ids.json")
    got = json.loads((tmp_path / "ids.json").read_text())
    assert (got["horizon"], got["dim"]) == shape
    want = [ref.encode(c.astype(np.float64)) for c in chunks]
    assert got["ids"] == want

    run("fast", "decode", "--tokenizer", FAST_DIR, "--ids", tmp_path / "ids.json",
        "--horizon", shape[0], "--dim", shape[1], "--out", tmp_path / "d.npy")
    decoded = np.load(tmp_path / "d.npy")
    expect = np.stack([ref.decode(ids, *shape) for ids in want])
    assert decoded.shape == expect.shape
    assert np.max(np.abs(decoded - expect)) <= 1e-9


def test_relaxed_and_official_on_damaged_ids(tmp_path, ref):
    rng = np.random.default_rng(3)
    chunks = smooth_chunks(rng, 30, 10, 7)
    lists = [ref.encode(c.astype(np.float64)) for c in chunks]
    damaged = [ids[:-1] if i % 3 == 0 else ids + ids[:2] if i % 3 == 1 else ids[:1] + [5000] + ids[1:]
               for i, ids in enumerate(lists)]
    (tmp_path / "ids.json").write_text(json.dumps(damaged))
    for mode, fn in (("official", ref.decode), ("relaxed", ref.decode_relaxed)):
        run("fast", "decode", "--tokenizer", FAST_DIR, "--ids", tmp_path / "ids.json", "--horizon", 10,
            "--dim", 7, "--mode", mode, "--out", tmp_path / f"{mode}.npy")
        got = np.load(tmp_path / f"{mode}.npy")
        expect = np.stack([fn(ids, 10, 7) for ids in damaged])
        assert np.max(np.abs(got - expect)) <= 1e-9, mode
    strict = run("fast", "decode", "--tokenizer", FAST_DIR, "--ids", tmp_path / "ids.json", "--horizon", 10,
                 "--dim", 7, "--mode", "strict", "--out", tmp_path / "s.npy", check=False)
    assert strict.returncode != 0 and "coefficients, expected" in strict.stderr
    assert not (tmp_path / "s.npy").exists(), "no half-written output"


def test_fit_output_loads_in_python(tmp_path):
    rng = np.random.default_rng(9)
    chunks = np.concatenate([smooth_chunks(rng, 200, 10, 7)])
    np.save(tmp_path / "a.npy", chunks)
    proc = run("fast", "fit", "--actions", tmp_path / "a.npy", "--vocab", 512, "--out", tmp_path / "tok")
    report = json.loads(proc.stdout)
    ours = FastReference.from_pretrained(tmp_path / "tok")  # transformers + tokenizers load it
    theirs = FastReference.fit([c.astype(np.float64) for c in chunks], scale=10, vocab_size=512)
    assert report["min_token"] == ours.min_token == theirs.min_token
    assert ours.bpe_tokenizer.get_vocab().keys() == theirs.bpe_tokenizer.get_vocab().keys()
    for c in chunks[:20].astype(np.float64):
        ids = ours.encode(c)
        assert np.max(np.abs(ours.decode(ids, 10, 7) - theirs.decode(theirs.encode(c), 10, 7))) <= 1e-9
    # The Rust-written tokenizer encodes in Rust as in Python.
    np.save(tmp_path / "b.npy", chunks[:5])
    run("fast", "encode", "--tokenizer", tmp_path / "tok", "--actions", tmp_path / "b.npy", "--out", tmp_path / "ids.json")
    assert json.loads((tmp_path / "ids.json").read_text())["ids"] == [ours.encode(c.astype(np.float64)) for c in chunks[:5]]


@pytest.mark.parametrize("value,needle", [(np.nan, "not a finite"), (np.inf, "expected a finite number"),
                                          (1.0e6, "past U+10FFFF"), ((0xD800 - 354) / 10.0, "surrogate")])
def test_bad_actions_are_errors(tmp_path, value, needle):
    a = np.zeros((1, 1), np.float64)
    a[0, 0] = value
    np.save(tmp_path / "a.npy", a)
    proc = run("fast", "encode", "--tokenizer", FAST_DIR, "--actions", tmp_path / "a.npy", check=False)
    assert proc.returncode != 0
    assert needle.split()[-1] in proc.stderr, proc.stderr


def test_bad_files_are_errors(tmp_path):
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    proc = run("fast", "encode", "--tokenizer", FAST_DIR, "--actions", tmp_path / "bad.npy", check=False)
    assert proc.returncode != 0 and "not a .npy file" in proc.stderr
    np.save(tmp_path / "i.npy", np.zeros((2, 3), np.int64))
    proc = run("fast", "encode", "--tokenizer", FAST_DIR, "--actions", tmp_path / "i.npy", check=False)
    assert proc.returncode != 0 and "float32/float64" in proc.stderr
    (tmp_path / "ids.json").write_text("[1, 2,")
    proc = run("fast", "decode", "--tokenizer", FAST_DIR, "--ids", tmp_path / "ids.json", "--horizon", 2,
               "--dim", 2, "--out", tmp_path / "o.npy", check=False)
    assert proc.returncode != 0 and "malformed JSON" in proc.stderr
    empty = tmp_path / "empty_tok"
    empty.mkdir()
    np.save(tmp_path / "a.npy", np.zeros((2, 2)))
    proc = run("fast", "encode", "--tokenizer", empty, "--actions", tmp_path / "a.npy", check=False)
    assert proc.returncode != 0 and "processor_config.json" in proc.stderr
