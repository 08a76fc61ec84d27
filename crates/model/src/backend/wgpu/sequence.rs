//! The Gated DeltaNet sequence ops: the depthwise causal conv (+SiLU) with its carried state, and
//! the gated delta rule. The delta rule runs the token recurrence in both modes: the chunked WY
//! form is a CPU speed device (matrix products over a chunk), and on the GPU the recurrence with
//! one thread per state column is already parallel over heads × Dv; the result equals the
//! chunked one up to rounding (tested against both, `tests/kernels.rs`).

use super::registry::{grid, word, Bind, Kernel, Spec};
use super::WgpuStorage;
use crate::backend::{DeltaRuleDims, DeltaRuleMode};
use crate::{DType, Result};

/// The delta rule keeps a state column of this many floats per thread in registers.
const MAX_K_DIM: usize = 256;

pub(super) fn causal_conv1d_silu(
    x: &WgpuStorage,
    weight: &WgpuStorage,
    state: Option<&WgpuStorage>,
    len: usize,
    channels: usize,
    kernel: usize,
) -> Result<(WgpuStorage, WgpuStorage)> {
    x.f32_only("causal_conv1d")?;
    weight.f32_only("conv weight")?;
    x.same_device(weight, "causal_conv1d")?;
    if let Some(s) = state {
        s.f32_only("conv state")?;
        x.same_device(s, "causal_conv1d")?;
    }
    let ctx = x.ctx();
    let y = WgpuStorage::output(ctx, "causal_conv1d", len * channels, DType::F32)?;
    let new_state = WgpuStorage::output(ctx, "causal_conv1d state", kernel * channels, DType::F32)?;
    if len.max(kernel) * channels == 0 {
        return Ok((y, new_state));
    }
    ctx.dispatch(
        Kernel::CausalConv,
        Spec::None,
        &[
            word(len)?,
            word(channels)?,
            word(kernel)?,
            u32::from(state.is_some()),
        ],
        &[
            Bind::Whole(&x.buf),
            Bind::Whole(&weight.buf),
            state.map_or(Bind::Absent, |s| Bind::Whole(&s.buf)),
            Bind::Whole(&y.buf),
            Bind::Whole(&new_state.buf),
        ],
        grid(ctx, (len.max(kernel) * channels) as u64)?,
    )?;
    Ok((y, new_state))
}

#[allow(clippy::too_many_arguments)]
pub(super) fn gated_delta_rule(
    q: &WgpuStorage,
    k: &WgpuStorage,
    v: &WgpuStorage,
    g: &WgpuStorage,
    beta: &WgpuStorage,
    state: Option<&WgpuStorage>,
    d: DeltaRuleDims,
    // Both modes give the recurrence's result; see the module note.
    _mode: DeltaRuleMode,
) -> Result<(WgpuStorage, WgpuStorage)> {
    for (t, what) in [
        (q, "delta rule q"),
        (k, "delta rule k"),
        (v, "delta rule v"),
        (g, "delta rule g"),
        (beta, "delta rule beta"),
    ] {
        t.f32_only(what)?;
        q.same_device(t, "gated_delta_rule")?;
    }
    if let Some(s) = state {
        s.f32_only("delta rule state")?;
        q.same_device(s, "gated_delta_rule")?;
    }
    let ctx = q.ctx();
    if d.k_dim > MAX_K_DIM {
        return Err(ctx.error(format!(
            "the delta-rule kernel keeps state columns of up to {MAX_K_DIM} floats, got k_dim {}",
            d.k_dim
        )));
    }
    let out = WgpuStorage::output(
        ctx,
        "gated_delta_rule",
        d.len * d.v_heads * d.v_dim,
        DType::F32,
    )?;
    let new_state = WgpuStorage::output(
        ctx,
        "gated_delta_rule state",
        d.v_heads * d.k_dim * d.v_dim,
        DType::F32,
    )?;
    if d.v_heads * d.v_dim == 0 {
        return Ok((out, new_state));
    }
    if d.k_dim == 0 {
        ctx.clear(&out.buf, out.buf.len_bytes)?;
        return Ok((out, new_state));
    }
    ctx.dispatch(
        Kernel::DeltaRule,
        Spec::DeltaRule {
            k_dim: word(d.k_dim)?,
        },
        &[
            word(d.len)?,
            word(d.k_heads)?,
            word(d.v_heads)?,
            word(d.k_dim)?,
            word(d.v_dim)?,
            u32::from(state.is_some()),
        ],
        &[
            Bind::Whole(&q.buf),
            Bind::Whole(&k.buf),
            Bind::Whole(&v.buf),
            Bind::Whole(&g.buf),
            Bind::Whole(&beta.buf),
            state.map_or(Bind::Absent, |s| Bind::Whole(&s.buf)),
            Bind::Whole(&out.buf),
            Bind::Whole(&new_state.buf),
        ],
        [word(d.v_dim.div_ceil(64))?, word(d.v_heads)?, 1],
    )?;
    Ok((out, new_state))
}
