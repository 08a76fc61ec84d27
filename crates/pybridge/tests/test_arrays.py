"""numpy arguments in any memory layout: a non-contiguous view (transposed, sliced, reversed,
Fortran order) is read in C order and gives exactly the chunk of its contiguous copy; float64 state
and noise are cast to float32; lists work where arrays do."""

from __future__ import annotations

import numpy as np
import pytest

CASE = "tiny_a15_f32"


@pytest.fixture(scope="module")
def setup(policies, goldens):
    g = goldens[CASE]
    policy = policies[CASE]
    img = g.images["image"]
    reference = policy.infer({"image": img}, g.state, g.task, seed=3).actions_model
    return policy, g, img, reference


def layouts(img: np.ndarray) -> dict[str, np.ndarray]:
    h, w, _ = img.shape
    wide = np.zeros((h + 6, w + 10, 3), np.uint8)
    wide[3:3 + h, 5:5 + w] = img
    strided = np.zeros((2 * h, 2 * w, 3), np.uint8)
    strided[::2, ::2] = img
    planar = np.ascontiguousarray(img.transpose(2, 0, 1))  # [3, H, W] memory, viewed as [H, W, 3]
    flipped = np.ascontiguousarray(img[::-1, ::-1])
    return {
        "sliced": wide[3:3 + h, 5:5 + w],
        "strided": strided[::2, ::2],
        "transposed": np.ascontiguousarray(img.transpose(1, 0, 2)).transpose(1, 0, 2),
        "channel_planes": planar.transpose(1, 2, 0),
        "fortran": np.asfortranarray(img),
        "reversed": flipped[::-1, ::-1],
        "read_only": np.frombuffer(img.tobytes(), np.uint8).reshape(img.shape),
    }


@pytest.mark.parametrize("layout", ["sliced", "strided", "transposed", "channel_planes", "reversed", "read_only",
                                    "fortran"])
def test_image_layout_gives_the_same_chunk(setup, layout):
    policy, g, img, reference = setup
    view = layouts(img)[layout]
    np.testing.assert_array_equal(view, img)
    if layout not in ("read_only",):
        assert not view.flags.c_contiguous, f"{layout} is contiguous: not the case under test"
    chunk = policy.infer({"image": view}, g.state, g.task, seed=3)
    assert chunk.actions_model.tobytes() == reference.tobytes(), f"{layout} image gave another chunk"


def test_state_layouts_and_dtypes(setup):
    policy, g, img, reference = setup
    spaced = np.zeros(2 * g.state.size, np.float32)
    spaced[::2] = g.state
    for state in (spaced[::2], g.state.astype(np.float64), list(map(float, g.state)), tuple(map(float, g.state))):
        chunk = policy.infer({"image": img}, state, g.task, seed=3)
        assert chunk.actions_model.tobytes() == reference.tobytes(), type(state)


@pytest.fixture(scope="module")
def noise_reference(setup):
    policy, g, img, _ = setup
    return policy.infer({"image": img}, g.state, g.task, noise=g.noise).actions_model


@pytest.mark.parametrize("kind", ["float64", "list", "strided"])
def test_noise_layouts_and_dtypes(setup, noise_reference, kind):
    policy, g, img, _ = setup
    spaced = np.zeros((50, 64), np.float32)
    spaced[:, ::2] = g.noise
    noise = {"float64": g.noise.astype(np.float64), "list": g.noise.tolist(), "strided": spaced[:, ::2]}[kind]
    got = policy.infer({"image": img}, g.state, g.task, noise=noise).actions_model
    assert got.tobytes() == noise_reference.tobytes()



def test_fortran_ordered_noise(setup, noise_reference):
    policy, g, img, _ = setup
    noise = np.asfortranarray(g.noise)  # also what `np.ascontiguousarray(x.T).T` gives
    taps = policy.taps({"image": img}, g.state, g.task, noise=noise)
    np.testing.assert_array_equal(taps["step.0.x"], g.noise, err_msg="the sampler started from other noise")


def test_results_are_owned_writable_arrays(setup):
    policy, g, img, _ = setup
    chunk = policy.infer({"image": img}, g.state, g.task, seed=3)
    for arr in (chunk.actions, chunk.actions_model):
        assert arr.flags.c_contiguous and arr.flags.writeable
    before = chunk.actions_model.copy()
    chunk.actions_model[0, 0] += 1.0  # one chunk's arrays are its own
    assert policy.infer({"image": img}, g.state, g.task, seed=3).actions_model.tobytes() == before.tobytes()
