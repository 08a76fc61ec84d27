//! Elementwise and row ops: unary maps, broadcast binaries, norms (RMS, LayerNorm, L2, gated
//! RMS), rotary embedding, dtype casts.

use super::registry::{grid, word, Bind, Kernel, Spec};
use super::WgpuStorage;
use crate::backend::{BinaryOp, NormOp, UnaryOp};
use crate::{DType, Error, Result};

pub(super) fn unary(x: &WgpuStorage, op: UnaryOp) -> Result<WgpuStorage> {
    x.f32_only("unary")?;
    let ctx = x.ctx();
    let (code, mul, add) = match op {
        UnaryOp::Silu => (0, 0.0, 0.0),
        UnaryOp::Sigmoid => (1, 0.0, 0.0),
        UnaryOp::Exp => (2, 0.0, 0.0),
        UnaryOp::Neg => (3, 0.0, 0.0),
        UnaryOp::GeluTanh => (4, 0.0, 0.0),
        UnaryOp::GeluErf => (5, 0.0, 0.0),
        UnaryOp::Softplus => (6, 0.0, 0.0),
        UnaryOp::Affine { mul, add } => (7, mul, add),
    };
    let out = WgpuStorage::output(ctx, "unary", x.len, DType::F32)?;
    ctx.dispatch(
        Kernel::Unary,
        Spec::None,
        &[word(x.len)?, code, f32::to_bits(mul), f32::to_bits(add)],
        &[Bind::Whole(&x.buf), Bind::Whole(&out.buf)],
        grid(ctx, x.len as u64)?,
    )?;
    Ok(out)
}

pub(super) fn binary(a: &WgpuStorage, b: &WgpuStorage, op: BinaryOp) -> Result<WgpuStorage> {
    a.f32_only("binary (lhs)")?;
    b.f32_only("binary (rhs)")?;
    a.same_device(b, "binary")?;
    let ctx = a.ctx();
    let out = WgpuStorage::output(ctx, "binary", a.len, DType::F32)?;
    if a.len == 0 {
        return Ok(out);
    }
    let code = match op {
        BinaryOp::Add => 0,
        BinaryOp::Mul => 1,
    };
    ctx.dispatch(
        Kernel::Binary,
        Spec::None,
        &[word(a.len)?, word(b.len.max(1))?, code],
        &[
            Bind::Whole(&a.buf),
            Bind::Whole(&b.buf),
            Bind::Whole(&out.buf),
        ],
        grid(ctx, a.len as u64)?,
    )?;
    Ok(out)
}

fn optional(s: Option<&WgpuStorage>) -> Bind<'_> {
    s.map_or(Bind::Absent, |s| Bind::Whole(&s.buf))
}

/// Every norm; `gate` selects the gated RMS norm (then `op` is `Rms`).
pub(super) fn norm(
    x: &WgpuStorage,
    op: NormOp,
    row_len: usize,
    weight: Option<&WgpuStorage>,
    bias: Option<&WgpuStorage>,
    gate: Option<&WgpuStorage>,
) -> Result<WgpuStorage> {
    x.f32_only("norm")?;
    for (p, what) in [
        (weight, "norm weight"),
        (bias, "norm bias"),
        (gate, "norm gate"),
    ] {
        if let Some(p) = p {
            p.f32_only(what)?;
            x.same_device(p, "norm")?;
        }
    }
    let ctx = x.ctx();
    let out = WgpuStorage::output(ctx, "norm", x.len, DType::F32)?;
    let rows = x.len.checked_div(row_len).unwrap_or(0);
    if rows == 0 {
        return Ok(out);
    }
    let (code, eps) = match (op, gate.is_some()) {
        (NormOp::Rms { eps }, false) => (0, eps),
        (NormOp::Layer { eps }, _) => (1, eps),
        (NormOp::L2 { eps }, _) => (2, eps),
        (NormOp::Rms { eps }, true) => (3, eps),
    };
    // One workgroup per row, folded into y past the per-dimension limit.
    let max = ctx.limits.max_compute_workgroups_per_dimension as usize;
    let gx = rows.min(max);
    let gy = rows.div_ceil(gx);
    ctx.dispatch(
        Kernel::Norm,
        Spec::None,
        &[
            word(rows)?,
            word(row_len)?,
            code,
            eps.to_bits(),
            u32::from(weight.is_some()),
            u32::from(bias.is_some()),
        ],
        &[
            Bind::Whole(&x.buf),
            optional(weight),
            optional(bias),
            optional(gate),
            Bind::Whole(&out.buf),
        ],
        [word(gx)?, word(gy)?, 1],
    )?;
    Ok(out)
}

/// `shape` = [tokens, heads, head_dim, rotary_dim].
pub(super) fn rope(
    x: &WgpuStorage,
    cos: &WgpuStorage,
    sin: &WgpuStorage,
    shape: [usize; 4],
) -> Result<WgpuStorage> {
    x.f32_only("rope")?;
    cos.f32_only("rope cos")?;
    sin.f32_only("rope sin")?;
    x.same_device(cos, "rope")?;
    x.same_device(sin, "rope")?;
    let ctx = x.ctx();
    let out = WgpuStorage::output(ctx, "rope", x.len, DType::F32)?;
    if x.len == 0 {
        return Ok(out);
    }
    let params = shape.map(word).into_iter().collect::<Result<Vec<u32>>>()?;
    ctx.dispatch(
        Kernel::Rope,
        Spec::None,
        &params,
        &[
            Bind::Whole(&x.buf),
            Bind::Whole(&cos.buf),
            Bind::Whole(&sin.buf),
            Bind::Whole(&out.buf),
        ],
        grid(ctx, x.len as u64)?,
    )?;
    Ok(out)
}

pub(super) fn to_dtype(x: &WgpuStorage, dtype: DType) -> Result<WgpuStorage> {
    let ctx = x.ctx();
    let mode = match (x.dtype, dtype) {
        (from, to) if from == to => return Ok(x.clone()),
        (DType::F32, DType::BF16) => 0,
        (DType::BF16, DType::F32) => 1,
        (DType::I64, DType::F32) => 2,
        (from, to) => return Err(Error::Msg(format!("no conversion from {from} to {to}"))),
    };
    let out = WgpuStorage::output(ctx, "to_dtype", x.len, dtype)?;
    if x.len == 0 {
        return Ok(out);
    }
    // f32 → bf16 runs one thread per output word (two values), the others one per element.
    let threads = if mode == 0 { x.len.div_ceil(2) } else { x.len };
    ctx.dispatch(
        Kernel::Cast,
        Spec::None,
        &[word(x.len)?, mode],
        &[Bind::Whole(&x.buf), Bind::Whole(&out.buf)],
        grid(ctx, threads as u64)?,
    )?;
    Ok(out)
}
