"""The building blocks from Python: `Qwen35.logits` against the transformers goldens of
tests/fixtures/qwen35 and tests/fixtures/vision, `FastTokenizer` against the reference vectors of
tests/fixtures/tokenize, `PromptBuilder` against the policy's own prompt, `state_bins` by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _support import FIXTURES, POLICY_CASES, max_abs, read_safetensors

LOGIT_TOL = 1e-4
TOKENIZE = FIXTURES / "tokenize"


# ---------------------------------------------------------------------------------------- Qwen35


@pytest.fixture(scope="module")
def qwen(internvla):
    cache = {}

    def load(case: str):
        if case not in cache:
            cache[case] = internvla.Qwen35.load(FIXTURES / case)
        return cache[case]

    return load


@pytest.mark.parametrize("case", ["qwen35/tiny_causal_bf16", "qwen35/tiny_causal_tied_sharded"])
@pytest.mark.parametrize("prompt", ["short", "long"])
def test_qwen35_logits_match_transformers(qwen, case, prompt):
    golden = read_safetensors(FIXTURES / case / "golden.safetensors")
    logits = qwen(case).logits(golden[f"{prompt}.input_ids"])
    want = golden[f"{prompt}.logits"]
    assert logits.dtype == np.float32 and logits.shape == want.shape
    d = max_abs(logits, want)
    assert d <= LOGIT_TOL, f"{case} {prompt}: logits |Δ| {d:.3e}"


def test_qwen35_vlm_checkpoint_text_logits(qwen):
    case = "qwen35/tiny_vlm_untied"
    golden = read_safetensors(FIXTURES / case / "golden.safetensors")
    assert max_abs(qwen(case).logits(golden["short.input_ids"]), golden["short.logits"]) <= LOGIT_TOL


def test_qwen35_ids_as_list_or_any_integer_dtype(qwen):
    case = "qwen35/tiny_causal_bf16"
    ids = read_safetensors(FIXTURES / case / "golden.safetensors")["short.input_ids"]
    want = qwen(case).logits(ids)
    for form in (ids.tolist(), ids.astype(np.int32), ids.astype(np.uint16), ids[::-1].copy()[::-1]):
        assert qwen(case).logits(form).tobytes() == want.tobytes()


def test_qwen35_bad_ids(internvla, qwen):
    lm = qwen("qwen35/tiny_causal_bf16")
    with pytest.raises(TypeError) as e:
        lm.logits(np.array([1.0, 2.0]))
    assert isinstance(e.value, internvla.InputTypeError) and "ids" in str(e.value), e.value
    with pytest.raises(ValueError) as e:
        lm.logits(np.array([1, -2]))
    assert isinstance(e.value, internvla.InputError) and "ids" in str(e.value), e.value
    with pytest.raises(ValueError) as e:
        lm.logits(np.array([[1, 2]]))
    assert isinstance(e.value, internvla.InputError) and "ids" in str(e.value), e.value
    with pytest.raises(ValueError) as e:
        lm.logits([1, 2], images=[np.zeros((8, 8, 3), np.uint8)])
    assert isinstance(e.value, internvla.InputError) and "text-only" in str(e.value), e.value


def test_qwen35_with_images(internvla, qwen):
    """The vision golden feeds float images (not multiples of 1/255) and `logits` takes uint8 frames, so
    only the rows before the first image can be held to the golden; the image rows are checked for
    shape, determinism and that the image changes them."""
    case = "vision/tiny_vlm"
    cfg = json.loads((FIXTURES / case / "config.json").read_text())
    golden = read_safetensors(FIXTURES / case / "golden.safetensors")
    ids, pad = golden["input_ids"], cfg["image_token_id"]
    collapsed = np.array([t for i, t in enumerate(ids) if not (t == pad and i > 0 and ids[i - 1] == pad)])
    frames = [np.round(golden[f"image.{k}"].transpose(1, 2, 0) * 255).astype(np.uint8) for k in range(2)]
    lm = qwen(case)
    logits = lm.logits(collapsed, images=frames)
    assert logits.shape == golden["logits"].shape, "one <|image_pad|> per image, expanded to its token count"
    first = int(np.argmax(ids == cfg["vision_start_token_id"]))
    assert max_abs(logits[:first + 1], golden["logits"][:first + 1]) <= LOGIT_TOL
    assert lm.logits(collapsed, images=frames).tobytes() == logits.tobytes()
    other = lm.logits(collapsed, images=[255 - frames[0], frames[1]])
    assert not np.array_equal(other[first + 1:], logits[first + 1:]), "the image did not reach the logits"
    with pytest.raises(ValueError) as e:
        lm.logits(collapsed, images=frames[:1])
    assert isinstance(e.value, internvla.InputError) and "image" in str(e.value), e.value
    with pytest.raises(TypeError) as e:
        lm.logits(collapsed, images=[frames[0].astype(np.float32), frames[1]])
    assert isinstance(e.value, internvla.InputTypeError) and "images[0]" in str(e.value), e.value


# ------------------------------------------------------------------------------------ FastTokenizer
# A port of python/training/internvla_ref/testgen.py (splitmix64 chunks, IEEE-exact, bit for bit).

MASK64 = (1 << 64) - 1


class SplitMix64:
    def __init__(self, seed: int):
        self.state = seed & MASK64

    def next_u64(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    def uniform(self) -> float:
        return float(self.next_u64() >> 11) * (1.0 / 9007199254740992.0)

    def below(self, n: int) -> int:
        return self.next_u64() % n


def make_chunk(horizon: int, dim: int, index: int) -> np.ndarray:
    rng = SplitMix64(((horizon << 40) | (dim << 24) | index) & MASK64)
    k, sub = index % 20, index // 20
    out = [[0.0] * dim for _ in range(horizon)]
    if k < 12:
        amp = 0.05 + 0.95 * rng.uniform()
        x, drift = [0.0] * dim, [0.0] * dim
        for d in range(dim):
            x[d] = (2.0 * rng.uniform() - 1.0) * amp
            drift[d] = (2.0 * rng.uniform() - 1.0) * amp * 0.1
        for t in range(horizon):
            for d in range(dim):
                x[d] = x[d] + drift[d] + (2.0 * rng.uniform() - 1.0) * amp * 0.05
                out[t][d] = x[d]
    elif k in (12, 13):
        amp = 1.0 if k == 12 else 0.2
        out = [[(2.0 * rng.uniform() - 1.0) * amp for _ in range(dim)] for _ in range(horizon)]
    elif k == 14:
        variant, level = sub % 3, float(sub % 17 - 8) * 0.125
        out = [[0.0 if variant == 0 else (0.0 if t * 2 < horizon else 0.5) if variant == 1 else level
                for _ in range(dim)] for t in range(horizon)]
    elif k == 15:
        big = [20.0, 60.0, 200.0, 700.0][sub % 4]
        out = [[(2.0 * rng.uniform() - 1.0) * big for _ in range(dim)] for _ in range(horizon)]
    elif k == 16:
        big = [5.0, 50.0, 300.0][sub % 3]
        out = [[-big * (0.5 + 0.5 * rng.uniform()) for _ in range(dim)] for _ in range(horizon)]
    elif k == 17:
        for _ in range(3):
            t, d = rng.below(horizon), rng.below(dim)
            out[t][d] = (2.0 * rng.uniform() - 1.0) * 10.0
    elif k == 18:
        out = [[(float(t) / float(horizon) * 2.0 - 1.0) * (float(d + 1) / float(dim)) for d in range(dim)]
               for t in range(horizon)]
    else:
        out = [[float(rng.below(17)) * 0.125 - 1.0 for _ in range(dim)] for _ in range(horizon)]
    return np.asarray(out, dtype=np.float64).astype(np.float32)


def checksum(chunk: np.ndarray) -> int:
    return int(np.ascontiguousarray(chunk, np.float32).view(np.uint32).astype(np.uint64).sum(dtype=np.uint64))


@pytest.fixture(scope="module")
def vectors() -> dict:
    return json.loads((TOKENIZE / "fast_vectors.json").read_text())


@pytest.fixture(scope="module")
def decodes() -> np.ndarray:
    return np.load(TOKENIZE / "fast_decodes.npy")


@pytest.fixture(scope="module")
def fast(internvla):
    return internvla.FastTokenizer.load(TOKENIZE / "fast_tiny")


def sample_cases(vectors: dict, per_shape: int = 40) -> list[dict]:
    picked, seen = [], {}
    for case in vectors["cases"]:
        key = tuple(case["shape"])
        if seen.get(key, 0) < per_shape:
            seen[key] = seen.get(key, 0) + 1
            picked.append(case)
    return picked


def test_fast_encode_matches_the_reference_ids(fast, vectors):
    assert vectors["tokenizer"] == "fast_tiny"
    for case in sample_cases(vectors):
        chunk = make_chunk(*case["shape"], case["index"])
        assert checksum(chunk) == int(case["checksum"]), f"generator port differs at #{case['index']}"
        assert fast.encode(chunk) == case["ids"], f"{case['shape']} #{case['index']} ({case['kind']})"


def test_fast_decode_matches_the_reference(fast, vectors, decodes):
    n = 0
    for case in sample_cases(vectors):
        if case.get("decode_offset") is None:
            continue
        h, d = case["shape"]
        got = fast.decode(case["ids"], h, d)
        want = decodes[case["decode_offset"]:case["decode_offset"] + h * d].reshape(h, d)
        assert got.dtype == np.float32 and got.shape == (h, d)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=f"#{case['index']}")
        n += 1
    assert n >= 40
    for dc in vectors["decode_cases"]:
        for mode in ("official", "relaxed"):
            off = dc[f"{mode}_offset"]
            want = decodes[off:off + dc["horizon"] * dc["dim"]].reshape(dc["horizon"], dc["dim"])
            got = fast.decode(np.asarray(dc["ids"], np.int64), dc["horizon"], dc["dim"], mode=mode)
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=f"{dc['name']} {mode}")


def test_fast_round_trip(internvla, fast, vectors, decodes, tmp_path):
    """encode → decode gives the reference decode (lossless cases give back the quantized chunk);
    save → load gives the same tokenizer."""
    fast.save(tmp_path / "saved")
    loaded = internvla.FastTokenizer.load(tmp_path / "saved")
    assert loaded.vocab_size == fast.vocab_size
    for case in sample_cases(vectors, per_shape=10):
        chunk = make_chunk(*case["shape"], case["index"])
        ids = fast.encode(chunk)
        assert loaded.encode(chunk) == ids
        h, d = case["shape"]
        back = fast.decode(ids, h, d, mode="strict")
        if case.get("decode_offset") is not None:
            want = decodes[case["decode_offset"]:case["decode_offset"] + h * d].reshape(h, d)
            np.testing.assert_allclose(back, want, rtol=1e-6, atol=1e-6)
        if case.get("lossless"):
            assert np.abs(back - chunk).max() <= 0.5 / vectors["scale"] * np.sqrt(h * d)


def test_fast_decode_modes_and_bad_ids(internvla, fast, vectors):
    case = vectors["cases"][0]
    h, d = case["shape"]
    truncated = case["ids"][:-3]
    assert not fast.decode(truncated, h, d, mode="official").any(), "official: zeros on any failure"
    assert fast.decode(truncated, h, d, mode="relaxed").any(), "relaxed: pads the missing coefficients"
    assert not fast.decode(np.array([], np.int64), h, d).any()
    with pytest.raises(ValueError) as e:
        fast.decode(truncated, h, d, mode="strict")
    assert isinstance(e.value, internvla.InputError), e.value
    with pytest.raises(ValueError) as e:
        fast.decode(case["ids"], h, d, mode="lenient")
    assert isinstance(e.value, internvla.InputError) and "lenient" in str(e.value), e.value
    with pytest.raises(TypeError) as e:
        fast.encode(np.zeros((h, d), np.int64))
    assert isinstance(e.value, internvla.InputTypeError) and "actions" in str(e.value), e.value


def test_fast_decode_of_an_empty_id_list(fast):
    assert not fast.decode([], 10, 7).any()


def test_fast_fit_reproduces_the_reference_fit(internvla, tmp_path):
    kinds = {"smooth", "noise", "constant", "spikes", "ramp"}  # no 1/8 multiples: exact rounding ties

    def kind(i: int) -> str:
        k = i % 20
        return "smooth" if k < 12 else {12: "noise", 13: "noise", 14: "constant", 15: "large", 16: "negative",
                                        17: "spikes", 18: "ramp", 19: "eighths"}[k]

    chunks = [make_chunk(h, d, i) for (h, d), count in (((10, 7), 300), ((50, 32), 60)) for i in range(count)
              if kind(i) in kinds]
    fitted, report = internvla.FastTokenizer.fit(chunks, scale=10.0, vocab_size=1024)
    assert set(report) >= {"min_token", "max_token", "chunks", "warning"}
    assert report["chunks"] == len(chunks)
    reference = json.loads((TOKENIZE / "fast_fit_reference" / "tokenizer.json").read_text())
    ref_proc = json.loads((TOKENIZE / "fast_fit_reference" / "processor_config.json").read_text())
    assert report["min_token"] == ref_proc["min_token"]
    fitted.save(tmp_path / "fit")
    ours = json.loads((tmp_path / "fit" / "tokenizer.json").read_text())
    assert ours["model"]["vocab"] == reference["model"]["vocab"], "vocabulary differs from the reference fit"
    assert ours["model"]["merges"] == reference["model"]["merges"], "merges differ from the reference fit"


# ----------------------------------------------------------------------------- prompt and state bins


@pytest.mark.parametrize("case", POLICY_CASES)
def test_prompt_builder_gives_the_policy_ids(internvla, policies, goldens, case):
    g, policy = goldens[case], policies[case]
    pre = policy.prepare(*g.observation())
    tokens = {length for _, length in pre["image_blocks"]}
    assert len(tokens) == 1, pre["image_blocks"]
    builder = internvla.PromptBuilder.load(g.bundle / "vlm", image_tokens=tokens.pop())
    out = builder.render(g.task, pre["state"], mode=g.meta["control_mode"], views=len(g.meta["cameras"]))
    assert out["text"] == g.meta["prompt_text"]
    np.testing.assert_array_equal(np.asarray(out["ids"]), pre["ids"])
    np.testing.assert_array_equal(np.asarray(out["ids"]), g.tensors["pre.prompt_ids"])
    assert len(out["attention_mask"]) == len(out["ids"]) and set(out["attention_mask"]) == {1}


def test_prompt_builder_bad_arguments(internvla, goldens):
    builder = internvla.PromptBuilder.load(goldens["tiny_a15_f32"].bundle / "vlm")
    with pytest.raises(ValueError) as e:
        builder.render("t", np.zeros(32, np.float32), views=4)
    assert isinstance(e.value, internvla.InputError) and "views" in str(e.value)
    with pytest.raises(ValueError) as e:
        builder.render("t", np.zeros(32, np.float32), mode="torque")
    assert isinstance(e.value, internvla.InputError) and "torque" in str(e.value)
    with pytest.raises(FileNotFoundError) as e:
        internvla.PromptBuilder.load(FIXTURES / "no_such_vlm")
    assert isinstance(e.value, internvla.AssetNotFoundError)


@pytest.mark.parametrize("case", POLICY_CASES)
def test_state_bins_of_the_golden_state(internvla, goldens, case):
    g = goldens[case]
    assert internvla.state_bins(g.tensors["pre.state_normalized"]) == g.tensors["pre.state_bins"].tolist()


def test_state_bins_by_hand(internvla):
    # u = s / 3; bin = digitize(u, linspace(-1, 1, 257)[:-1]) - 1 = floor((u + 1) · 128), -1 below -1, 255 from
    # 1 - 1/128 up; zero-padded to 32 (0 → 128); a longer state is kept whole.
    state = np.array([0.0, 3.0, -3.0, 1.5, -10.0, 0.3, 2.99, -2.99, 0.75], np.float32)
    want = [128, 255, 0, 192, -1, 140, 255, 0, 160] + [128] * 23
    assert internvla.state_bins(state) == want
    assert internvla.state_bins(state, max_state_dim=9) == want[:9]
    assert internvla.state_bins([0.0] * 40) == [128] * 40
    with pytest.raises(ValueError) as e:
        internvla.state_bins(np.array([0.0, np.nan], np.float32))
    assert isinstance(e.value, internvla.InputError) and "state" in str(e.value)
