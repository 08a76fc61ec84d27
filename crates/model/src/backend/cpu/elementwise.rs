//! Elementwise unary and binary kernels (rayon over large buffers).

use super::fastmath;
use crate::backend::{BinaryOp, UnaryOp};
use rayon::prelude::*;

const PAR_CHUNK: usize = 1 << 14;

pub(crate) use fastmath::{sigmoid, silu};

/// torch's softplus (beta 1, threshold 20).
#[inline]
pub(crate) fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

#[inline(always)]
fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    0.5 * x * (1.0 + fastmath::tanh(SQRT_2_OVER_PI * (x + 0.044715 * x * x * x)))
}

#[inline]
fn gelu_erf(x: f32) -> f32 {
    // erf in f64: the f32 result is then correctly rounded to well under 1e-7.
    let xd = x as f64;
    (0.5 * xd * (1.0 + libm::erf(xd / std::f64::consts::SQRT_2))) as f32
}

/// Applies `f` over a block; one instantiation per op, so each loop is branch-free and
/// vectorises at the dispatched width.
#[inline(always)]
fn map(out: &mut [f32], x: &[f32], f: impl Fn(f32) -> f32 + Copy) {
    fastmath::dispatch(
        #[inline(always)]
        || out.iter_mut().zip(x).for_each(|(o, &v)| *o = f(v)),
    )
}

fn apply(out: &mut [f32], x: &[f32], op: UnaryOp) {
    match op {
        UnaryOp::Silu => map(out, x, silu),
        UnaryOp::Sigmoid => map(out, x, sigmoid),
        UnaryOp::Exp => map(out, x, fastmath::exp),
        UnaryOp::Neg => map(out, x, |v| -v),
        UnaryOp::GeluTanh => map(out, x, gelu_tanh),
        UnaryOp::GeluErf => out.iter_mut().zip(x).for_each(|(o, &v)| *o = gelu_erf(v)),
        UnaryOp::Softplus => out.iter_mut().zip(x).for_each(|(o, &v)| *o = softplus(v)),
        UnaryOp::Affine { mul, add } => map(out, x, move |v| v * mul + add),
    }
}

pub(crate) fn unary(x: &[f32], op: UnaryOp) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    if x.len() >= 2 * PAR_CHUNK {
        out.par_chunks_mut(PAR_CHUNK)
            .zip(x.par_chunks(PAR_CHUNK))
            .for_each(|(o, i)| apply(o, i, op));
    } else {
        apply(&mut out, x, op);
    }
    out
}

/// `lhs ∘ rhs` where `rhs` repeats over `lhs` (lhs.len() is a multiple of rhs.len()).
pub(crate) fn binary(lhs: &[f32], rhs: &[f32], op: BinaryOp) -> Vec<f32> {
    let f = move |a: f32, b: f32| -> f32 {
        match op {
            BinaryOp::Add => a + b,
            BinaryOp::Mul => a * b,
        }
    };
    let mut out = vec![0.0f32; lhs.len()];
    let n = rhs.len();
    if n == lhs.len() {
        out.iter_mut()
            .zip(lhs.iter().zip(rhs))
            .for_each(|(o, (&a, &b))| *o = f(a, b));
    } else {
        let rows = |(o, a): (&mut [f32], &[f32])| {
            o.iter_mut()
                .zip(a.iter().zip(rhs))
                .for_each(|(o, (&a, &b))| *o = f(a, b))
        };
        if lhs.len() >= 2 * PAR_CHUNK {
            out.par_chunks_mut(n).zip(lhs.par_chunks(n)).for_each(rows);
        } else {
            out.chunks_mut(n).zip(lhs.chunks(n)).for_each(rows);
        }
    }
    out
}
