//! Shared test helpers: a seeded generator (no external crate), tolerance checks, and
//! [`for_each_backend!`], which turns one test body into one `#[test]` per compiled backend.
#![allow(dead_code, unused_imports, unused_macros)]

/// One test body, one `#[test]` per compiled backend, named `<test>::<backend>`
/// (`attention_gqa::cpu`), as candle's `test_device!`. The body gets the device and, where it
/// compares against a reference, that backend's error budget for the op:
///
/// ```ignore
/// for_each_backend! {
///     /// What the test checks.
///     fn attention_gqa(device, budget) budget { cpu: 1e-5 } {
///         // ... assert_close(what, &got, &want, budget) ...
///     }
/// }
/// for_each_backend! {
///     fn shape_errors(device) { /* no reference, no budget */ }
/// }
/// ```
///
/// The wgpu backend's tests come with `--features wgpu`: a body with a budget runs there with
/// its `wgpu:` budget (`budget { cpu: 1e-5, wgpu: 1e-4 }`; a body without a `wgpu:` budget is
/// listed as ignored until one is set), a body without a budget simply runs there. Without an
/// adapter a wgpu test fails, saying how to install one ([`wgpu_device`]).
macro_rules! for_each_backend {
    (@wgpu $wgpu:expr) => {
        #[cfg(feature = "wgpu")]
        #[test]
        fn wgpu() {
            run(&$crate::common::wgpu_device(), $wgpu)
        }
    };
    (@wgpu) => {
        #[cfg(feature = "wgpu")]
        #[test]
        #[ignore = "no wgpu error budget for this op yet"]
        fn wgpu() {
            run(&$crate::common::wgpu_device(), 0.0)
        }
    };
    (
        $(#[$meta:meta])*
        fn $name:ident($device:ident, $budget:ident)
        budget { cpu: $cpu:expr $(, wgpu: $wgpu:expr)? $(,)? }
        $body:block
    ) => {
        $(#[$meta])*
        mod $name {
            use super::*;

            fn run($device: &internvla_model::Device, $budget: f32) $body

            #[test]
            fn cpu() {
                run(&internvla_model::Device::Cpu, $cpu)
            }

            $crate::common::for_each_backend!(@wgpu $($wgpu)?);
        }
    };
    (
        $(#[$meta:meta])*
        fn $name:ident($device:ident)
        $body:block
    ) => {
        $(#[$meta])*
        mod $name {
            use super::*;

            fn run($device: &internvla_model::Device) $body

            #[test]
            fn cpu() {
                run(&internvla_model::Device::Cpu)
            }

            #[cfg(feature = "wgpu")]
            #[test]
            fn wgpu() {
                run(&$crate::common::wgpu_device())
            }
        }
    };
}
pub(crate) use for_each_backend;

/// Test data from the crate's seeded generator.
pub struct Rng(internvla_model::rng::SeededRng);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(internvla_model::rng::SeededRng::new(seed))
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.0.uniform() as f32
    }
    /// Normal with this standard deviation.
    pub fn normal(&mut self, std: f32) -> f32 {
        self.0.normal() as f32 * std
    }
    pub fn vec(&mut self, n: usize, std: f32) -> Vec<f32> {
        (0..n).map(|_| self.normal(std)).collect()
    }
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    let d = max_abs_diff(got, want);
    // The measured error of every comparison, for setting and reporting budgets.
    if std::env::var_os("INTERNVLA_PRINT_ERRORS").is_some() {
        eprintln!("max |Δ| {d:.2e} (budget {tol:.0e}): {what}");
    }
    assert!(d <= tol, "{what}: max |Δ| = {d:.3e} > {tol:.1e}");
}

/// An f32 tensor of `shape` holding `data` on `device` (test inputs are well-formed).
pub fn tensor(
    data: Vec<f32>,
    shape: &[usize],
    device: &internvla_model::Device,
) -> internvla_model::Tensor {
    internvla_model::Tensor::from_f32(data, shape.to_vec(), device).expect("test tensor")
}

/// The first wgpu adapter, for a wgpu test. Without one the test fails loudly (CI runs them on
/// Mesa's lavapipe, which `scripts/test.sh` installs), with how to get one.
#[cfg(feature = "wgpu")]
pub fn wgpu_device() -> internvla_model::Device {
    let device = internvla_model::Device::Wgpu(0);
    if let Err(e) = internvla_model::Tensor::zeros([1], &device) {
        panic!(
            "the wgpu tests need a GPU adapter and found none: {e}\n\
             install the software one with `apt-get install -y mesa-vulkan-drivers libvulkan1` \
             (scripts/test.sh does), or build without `--features wgpu`"
        );
    }
    device
}
