//! Row normalisations (RMS, LayerNorm, L2, gated RMS) and attention's row softmax. Statistics are summed
//! in f64: the result is then the exactly rounded f32 that torch's fp32 reductions approximate.

use super::elementwise::silu;
use super::fastmath;
use crate::backend::NormOp;
use rayon::prelude::*;

fn for_rows(out: &mut [f32], x: &[f32], row_len: usize, f: impl Fn(&mut [f32], &[f32]) + Sync) {
    if row_len == 0 {
        return;
    }
    if x.len() >= 1 << 15 {
        out.par_chunks_mut(row_len)
            .zip(x.par_chunks(row_len))
            .for_each(|(o, r)| f(o, r));
    } else {
        out.chunks_mut(row_len)
            .zip(x.chunks(row_len))
            .for_each(|(o, r)| f(o, r));
    }
}

/// Σ f(v) in f64, in 8 partial sums (so the adds do not wait on one another and the loop
/// vectorises), combined in a fixed order. The order moves the f64 sum by ~1e-16 relative, so
/// the f32 statistics are the same but at rare rounding ties, far inside every test's tolerance.
#[inline(always)]
fn sum_f64(r: &[f32], f: impl Fn(f32) -> f64) -> f64 {
    const LANES: usize = 8;
    let mut partial = [0.0f64; LANES];
    let mut chunks = r.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (p, &v) in partial.iter_mut().zip(chunk) {
            *p += f(v);
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|&v| f(v)).sum();
    partial.iter().sum::<f64>() + tail
}

#[inline(always)]
fn sum_sq(r: &[f32]) -> f64 {
    sum_f64(r, |v| (v as f64) * (v as f64))
}

pub(crate) fn norm(
    x: &[f32],
    op: NormOp,
    row_len: usize,
    weight: Option<&[f32]>,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    for_rows(&mut out, x, row_len, |o, r| {
        fastmath::dispatch(
            #[inline(always)]
            || norm_row(o, r, op, weight, bias),
        )
    });
    out
}

/// One row of [`norm`].
#[inline(always)]
fn norm_row(o: &mut [f32], r: &[f32], op: NormOp, weight: Option<&[f32]>, bias: Option<&[f32]>) {
    let row_len = r.len();
    match op {
        NormOp::Rms { eps } => {
            let inv = 1.0 / ((sum_sq(r) / row_len as f64) as f32 + eps).sqrt();
            o.iter_mut().zip(r).for_each(|(o, &v)| *o = v * inv);
        }
        NormOp::L2 { eps } => {
            let inv = 1.0 / (sum_sq(r) as f32 + eps).sqrt();
            o.iter_mut().zip(r).for_each(|(o, &v)| *o = v * inv);
        }
        NormOp::Layer { eps } => {
            let mean = sum_f64(r, |v| v as f64) / row_len as f64;
            let var = sum_f64(r, |v| (v as f64 - mean).powi(2)) / row_len as f64;
            let inv = 1.0 / (var as f32 + eps).sqrt();
            let mean = mean as f32;
            o.iter_mut()
                .zip(r)
                .for_each(|(o, &v)| *o = (v - mean) * inv);
        }
    }
    if let Some(w) = weight {
        o.iter_mut().zip(w).for_each(|(o, &w)| *o *= w);
    }
    if let Some(b) = bias {
        o.iter_mut().zip(b).for_each(|(o, &b)| *o += b);
    }
}

pub(crate) fn gated_rms_norm(
    x: &[f32],
    gate: &[f32],
    weight: &[f32],
    eps: f32,
    row_len: usize,
) -> Vec<f32> {
    let mut out = norm(x, NormOp::Rms { eps }, row_len, Some(weight), None);
    fastmath::dispatch(
        #[inline(always)]
        || out.iter_mut().zip(gate).for_each(|(o, &g)| *o *= silu(g)),
    );
    out
}

/// Softmax of one row in place; a row with no finite entry (all keys hidden) becomes zeros.
pub(crate) fn softmax_in_place(row: &mut [f32]) {
    // Every loop at the dispatched width (the max and the normalising product too).
    fastmath::dispatch(
        #[inline(always)]
        || softmax_row(row),
    )
}

#[inline(always)]
fn softmax_row(row: &mut [f32]) {
    // The max and the sum are kept in LANES partial results (combined at the end) so that both
    // loops vectorise: one running f32 total would chain every add on the previous one.
    const LANES: usize = 16;
    let mut maxes = [f32::NEG_INFINITY; LANES];
    let mut chunks = row.chunks_exact(LANES);
    for chunk in &mut chunks {
        maxes
            .iter_mut()
            .zip(chunk)
            .for_each(|(m, &x)| *m = m.max(x));
    }
    let max = chunks
        .remainder()
        .iter()
        .chain(&maxes)
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    if max == f32::NEG_INFINITY {
        row.fill(0.0);
        return;
    }
    let mut sums = [0.0f32; LANES];
    let mut chunks = row.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        for (v, s) in chunk.iter_mut().zip(sums.iter_mut()) {
            *v = fastmath::exp(*v - max);
            *s += *v;
        }
    }
    for (v, s) in chunks.into_remainder().iter_mut().zip(sums.iter_mut()) {
        *v = fastmath::exp(*v - max);
        *s += *v;
    }
    let inv = 1.0 / sums.iter().sum::<f32>();
    row.iter_mut().for_each(|v| *v *= inv);
}
