"""`Policy.load(..., device="wgpu")`: the whole policy on the wgpu backend (lavapipe in CI) gives the
CPU backend's actions ≤ 1e-3 (the issue's whole-forward budget) on the golden observation and noise.
A module built without the `wgpu` feature refuses the device with an error naming the feature."""

from __future__ import annotations

import os

import pytest

from _support import max_abs

WGPU_TOL = 1e-3


def test_wgpu_policy_matches_cpu(internvla, goldens, policies):
    g = goldens["tiny_a15_f32"]
    try:
        gpu = internvla.Policy.load(g.bundle, schedule=g.schedule, device="wgpu")
    except Exception as e:  # noqa: BLE001 - the message decides
        # scripts/test-pybridge.sh builds the module with wgpu and sets this: no silent skip in CI.
        required = os.environ.get("INTERNVLA_WGPU_TESTS") == "require"
        if "built without the `wgpu` feature" in str(e) and not required:
            pytest.skip("this module was built without the wgpu feature")
        raise
    want = policies["tiny_a15_f32"].infer(*g.observation(), noise=g.noise)
    got = gpu.infer(*g.observation(), noise=g.noise)
    d = max_abs(got.actions_model, want.actions_model)
    assert d <= WGPU_TOL, f"wgpu vs cpu actions |Δ| {d:.3e}"


def test_unknown_device_is_an_input_error(internvla, goldens):
    with pytest.raises(Exception, match="device"):
        internvla.Policy.load(goldens["tiny_a15_f32"].bundle, device="tpu")
