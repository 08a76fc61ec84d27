//! Shared test helpers: a seeded generator (no external crate) and tolerance checks.
#![allow(dead_code)]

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
    assert!(d <= tol, "{what}: max |Δ| = {d:.3e} > {tol:.1e}");
}

/// A CPU f32 tensor of `shape` holding `data` (test inputs are well-formed).
pub fn cpu_tensor(data: Vec<f32>, shape: &[usize]) -> internvla_model::Tensor {
    internvla_model::Tensor::from_f32(data, shape.to_vec(), &internvla_model::Device::Cpu)
        .expect("test tensor")
}
