"""Bad input from Python: each call raises the `internvla` exception of its kind (which is also the
builtin a caller expects), its message names the argument, and the policy object keeps working."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

CASE = "tiny_a15_f32"  # one camera, "image"; state of 7
GOOD_SEED = 5


@pytest.fixture(scope="module")
def policy(policies):
    return policies[CASE]


@pytest.fixture(scope="module")
def good(goldens):
    g = goldens[CASE]
    return {"images": g.images, "state": g.state, "task": g.task}


@pytest.fixture(scope="module")
def baseline(policy, good):
    return policy.infer(good["images"], good["state"], good["task"], seed=GOOD_SEED).actions_model.copy()


@pytest.fixture
def still_works(policy, good, baseline):
    """After the test body: the same policy object gives the same seeded chunk as before."""
    yield
    again = policy.infer(good["images"], good["state"], good["task"], seed=GOOD_SEED).actions_model
    assert again.tobytes() == baseline.tobytes(), "the policy changed after a rejected call"


def expect(exc_info, cls, *needles):
    err = exc_info.value
    assert isinstance(err, cls), f"{type(err).__module__}.{type(err).__name__} is not a {cls.__name__}: {err}"
    message = str(err)
    for needle in needles:
        assert needle in message, f"message lacks {needle!r}: {message}"


def image(good):
    return good["images"]["image"]


# ---- images


def test_float_image(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer({"image": image(good).astype(np.float32) / 255}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputTypeError, 'images["image"]', "uint8", "float32")


def test_int64_image(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer({"image": image(good).astype(np.int64)}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputTypeError, 'images["image"]', "uint8", "int64")


@pytest.mark.parametrize("shape", [(64, 80), (1, 64, 80, 3), (64 * 80 * 3,)], ids=["rank2", "rank4", "flat"])
def test_wrong_rank_image(internvla, policy, good, still_works, shape):
    with pytest.raises(ValueError) as e:
        policy.infer({"image": np.zeros(shape, np.uint8)}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputError, 'images["image"]', "[H, W, 3]", str(list(shape)))


def test_four_channel_image(internvla, policy, good, still_works):
    rgba = np.zeros((64, 80, 4), np.uint8)
    with pytest.raises(ValueError) as e:
        policy.infer({"image": rgba}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputError, 'images["image"]', "4 channels")


def test_str_image(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer({"image": "frame.png"}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputTypeError, 'images["image"]', "str")


def test_unknown_camera(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer({"cam_top": image(good)}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputError, '"cam_top"', "image")


def test_no_camera(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer({}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputError, "no camera", "image")


def test_non_str_camera_name(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer({0: image(good)}, good["state"], good["task"], seed=0)
    expect(e, internvla.InputTypeError, "images", "str")


def test_non_dict_images(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer([image(good)], good["state"], good["task"], seed=0)
    expect(e, internvla.InputTypeError, "images")


# ---- state


def test_state_of_wrong_length(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"][:-1], good["task"], seed=0)
    expect(e, internvla.InputError, "state", "6 values", "7")


def test_int_state(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer(good["images"], np.zeros(7, np.int64), good["task"], seed=0)
    expect(e, internvla.InputTypeError, "state", "int64")


def test_two_dimensional_state(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"][None], good["task"], seed=0)
    expect(e, internvla.InputError, "state", "[1, 7]")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_state(internvla, policy, good, still_works, bad):
    state = good["state"].copy()
    state[2] = bad
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], state, good["task"], seed=0)
    expect(e, internvla.InputError, "state[2]")


def test_str_state(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.infer(good["images"], "0.1,0.2,0.3", good["task"], seed=0)
    expect(e, internvla.InputTypeError, "state", "str")


# ---- noise and seed


@pytest.mark.parametrize("shape", [(50, 31), (49, 32), (1600,)], ids=["50x31", "49x32", "flat"])
def test_noise_of_wrong_shape(internvla, policy, good, still_works, shape):
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"], good["task"], noise=np.zeros(shape, np.float32))
    expect(e, internvla.InputError, "noise", str(list(shape)))


def test_non_finite_noise(internvla, policy, good, still_works):
    noise = np.zeros((50, 32), np.float32)
    noise[3, 4] = np.nan
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"], good["task"], noise=noise)
    expect(e, internvla.InputError, "noise", "NaN")


def test_noise_and_seed_both(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"], good["task"], noise=np.zeros((50, 32), np.float32), seed=1)
    expect(e, internvla.InputError, "noise", "seed")


def test_negative_seed(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.infer(good["images"], good["state"], good["task"], seed=-1)
    expect(e, internvla.InputError, "seed")


# ---- the same checks guard prepare and taps


def test_prepare_checks_its_input(internvla, policy, good, still_works):
    with pytest.raises(TypeError) as e:
        policy.prepare({"image": image(good).astype(np.float32)}, good["state"], good["task"])
    expect(e, internvla.InputTypeError, 'images["image"]')
    with pytest.raises(ValueError) as e:
        policy.prepare(good["images"], good["state"][:3], good["task"])
    expect(e, internvla.InputError, "state")


def test_taps_checks_its_input(internvla, policy, good, still_works):
    with pytest.raises(ValueError) as e:
        policy.taps(good["images"], good["state"], good["task"], noise=np.zeros((50, 31), np.float32))
    expect(e, internvla.InputError, "noise")
    with pytest.raises(ValueError) as e:
        policy.taps({"cam_top": image(good)}, good["state"], good["task"])
    expect(e, internvla.InputError, '"cam_top"')


# ---- loading


def test_missing_bundle_dir(internvla, tmp_path, still_works):
    missing = tmp_path / "no_such_bundle"
    with pytest.raises(FileNotFoundError) as e:
        internvla.Policy.load(missing)
    expect(e, internvla.AssetNotFoundError, str(missing))


def test_missing_vlm_file(internvla, goldens, tmp_path, still_works):
    bundle = tmp_path / "bundle"
    shutil.copytree(goldens[CASE].bundle, bundle)
    (bundle / "vlm" / "tokenizer.json").unlink()
    with pytest.raises(FileNotFoundError) as e:
        internvla.Policy.load(bundle)
    expect(e, internvla.AssetNotFoundError, "tokenizer.json")


def test_missing_vlm_dir_argument(internvla, goldens, tmp_path, still_works):
    with pytest.raises(FileNotFoundError) as e:
        internvla.Policy.load(goldens[CASE].bundle, vlm=tmp_path / "elsewhere")
    expect(e, internvla.AssetNotFoundError, "elsewhere")


def test_missing_embodiment_file(internvla, goldens, tmp_path, still_works):
    with pytest.raises(FileNotFoundError) as e:
        internvla.Policy.load(goldens[CASE].bundle, embodiment=tmp_path / "robot.toml")
    expect(e, internvla.AssetNotFoundError, "robot.toml")


@pytest.mark.parametrize("option,value", [("precision", "fp16"), ("schedule", "linear"), ("foresight", "never")])
def test_bad_option_value(internvla, goldens, still_works, option, value):
    with pytest.raises(ValueError) as e:
        internvla.Policy.load(goldens[CASE].bundle, **{option: value})
    expect(e, internvla.InputError, option, value)


def test_bad_device_value(internvla, goldens, still_works):
    with pytest.raises(ValueError) as e:
        internvla.Policy.load(goldens[CASE].bundle, device="cuda")
    expect(e, internvla.InputError, "device", "cuda")


def test_errors_share_the_base_class(internvla):
    for name in ("InputError", "InputTypeError", "BundleError", "AssetNotFoundError", "ModelError"):
        assert issubclass(getattr(internvla, name), internvla.Error)
    assert issubclass(internvla.InputError, ValueError) and issubclass(internvla.BundleError, ValueError)
    assert issubclass(internvla.InputTypeError, TypeError)
    assert issubclass(internvla.AssetNotFoundError, FileNotFoundError)
    assert issubclass(internvla.ModelError, RuntimeError)
