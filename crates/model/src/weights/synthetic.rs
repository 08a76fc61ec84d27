//! Seeded random weights for any model, drawn on the fly as the model asks for them (benchmarks
//! at real shapes, tests): a [`WeightLoader::random`] hands out a fresh tensor of the requested
//! shape for every name, so memory holds the model once and nothing is downloaded or written.

use super::{WeightDTypePolicy, WeightHandle, WeightLoader};
use crate::rng::SeededRng;
use crate::{Device, Result};
use rayon::prelude::*;

/// Values per independently seeded block, so large tensors are drawn in parallel and the result
/// does not depend on the thread count.
const BLOCK: usize = 1 << 16;

/// FNV-1a of a tensor name: each tensor gets its own stream.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Draws one tensor by what its name says it is: log decay rates, biases, norm weights
/// (zero-centered ones small around 0, gated/layer norms around 1), matrices uniform with
/// variance 1/in.
pub(crate) fn draw(seed: u64, name: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let fan_in = shape.last().copied().unwrap_or(1).max(1) as f64;
    let base = seed ^ name_hash(name);
    let plain_norm = shape.len() == 1
        && name.ends_with("weight")
        && (name.contains("linear_attn.norm") || name.contains("visual"));
    let value = move |rng: &mut SeededRng| -> f32 {
        let v = if name.ends_with("A_log") {
            (0.01 + rng.uniform() * 15.99).ln()
        } else if name.ends_with("dt_bias") {
            1.0 + 0.5 * rng.normal()
        } else if plain_norm {
            1.0 + 0.1 * rng.normal()
        } else if shape.len() == 1 {
            0.1 * rng.normal()
        } else {
            // Matrices: uniform with std 1/√fan_in (√3 half-width). Uniform, not normal: a
            // 2.7B-parameter model is drawn ~10× faster and benchmarks need only the scale.
            (2.0 * rng.uniform() - 1.0) * (3.0 / fan_in).sqrt()
        };
        v as f32
    };
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(BLOCK)
        .enumerate()
        .for_each(|(b, chunk)| {
            let mut rng =
                SeededRng::new(base.wrapping_add((b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
            chunk.iter_mut().for_each(|v| *v = value(&mut rng));
        });
    out
}

/// Loads a model with seeded random weights (drawn in f32; the `policy` decides how the loaded
/// model keeps them).
pub fn synthesize<T>(
    device: &Device,
    seed: u64,
    policy: WeightDTypePolicy,
    load: impl Fn(&WeightHandle<'_>) -> Result<T>,
) -> Result<T> {
    let loader = WeightLoader::random(seed, *device, policy);
    load(&loader.root())
}
