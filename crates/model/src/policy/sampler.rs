//! Flow-matching sampler, openpi convention (official_model.md §4): x ~ N(0, I) at t = 1, then
//! `num_inference_steps` Euler steps x ← x + dt·v(x, t), dt = −1/steps, t ← t + dt.

use crate::rng::SeededRng;
use crate::{Device, Result, Tensor};

/// How the step times are rounded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TimeSchedule {
    /// t accumulates in f32 (t ← t + dt): 1.0, 0.89999998, 0.79999995, …, the standard
    /// PyTorch path and the official default.
    #[default]
    Accumulated,
    /// t accumulates as a Python float (f64) and is cast to f32 per step: 1.0, 0.9, …, 0.1
    /// exactly rounded, as the official optimized backend does.
    Exact,
}

/// Whether the foresight tokens are run once per observation or with every step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ForesightMode {
    /// Once: their K/V and GDN state are cached and each step runs the 50 action tokens only.
    #[default]
    Cached,
    /// Every step, all 100 suffix tokens under the block mask (the official form).
    Recompute,
}

/// Sampler settings.
#[derive(Clone, Copy, Debug, Default)]
pub struct SamplerOptions {
    /// Step-time rounding.
    pub schedule: TimeSchedule,
    /// Foresight reuse.
    pub foresight: ForesightMode,
}

/// The f32 times t_0..t_{steps−1} and the f32 step dt.
pub fn step_times(steps: usize, schedule: TimeSchedule) -> (Vec<f32>, f32) {
    let dt64 = -1.0 / steps as f64;
    let dt = dt64 as f32;
    let times = match schedule {
        TimeSchedule::Accumulated => {
            let mut t = 1.0f32;
            (0..steps)
                .map(|_| {
                    let cur = t;
                    t += dt;
                    cur
                })
                .collect()
        }
        TimeSchedule::Exact => {
            let mut t = 1.0f64;
            (0..steps)
                .map(|_| {
                    let cur = t as f32;
                    t += dt64;
                    cur
                })
                .collect()
        }
    };
    (times, dt)
}

/// Seeded standard-normal noise [chunk, dim]: the same seed gives the same bytes.
pub fn seeded_noise(seed: u64, chunk: usize, dim: usize, device: &Device) -> Result<Tensor> {
    Tensor::from_f32(
        SeededRng::new(seed).normal_f32(chunk * dim),
        [chunk, dim],
        device,
    )
}
