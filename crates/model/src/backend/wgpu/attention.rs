//! Softmax attention with GQA on the fused kernel (`kernels/attention.wgsl`). Every mask kind
//! becomes a key range per query (built here, a few bytes), plus the explicit [lq, lk] mask when
//! there is one.

use super::registry::{word, Bind, Kernel, Spec};
use super::WgpuStorage;
use crate::backend::{AttentionDims, MaskSpec};
use crate::{DType, Result};

/// Workgroup size of the kernel (one thread per key of a block, per output dim of v).
const BLOCK: usize = 64;

pub(super) fn attention(
    q: &WgpuStorage,
    k: &WgpuStorage,
    v: &WgpuStorage,
    d: AttentionDims,
    mask: &MaskSpec<'_, WgpuStorage>,
) -> Result<WgpuStorage> {
    q.f32_only("attention q")?;
    k.f32_only("attention k")?;
    v.f32_only("attention v")?;
    q.same_device(k, "attention")?;
    q.same_device(v, "attention")?;
    let ctx = q.ctx();
    let out = WgpuStorage::output(ctx, "attention", d.lq * d.heads * d.v_dim, DType::F32)?;
    if d.lq * d.heads * d.v_dim == 0 {
        return Ok(out);
    }
    // Keys [lo, hi) each query may see before the explicit mask.
    let mut ranges = Vec::with_capacity(2 * d.lq);
    match mask {
        MaskSpec::None | MaskSpec::Visible(_) => {
            for _ in 0..d.lq {
                ranges.extend([0, word(d.lk)?]);
            }
        }
        MaskSpec::Causal { offset } => {
            for i in 0..d.lq {
                ranges.extend([0, word((offset + i + 1).min(d.lk))?]);
            }
        }
        MaskSpec::Segments(segments) => {
            let mut start = 0;
            for &len in segments.iter() {
                for _ in 0..len {
                    ranges.extend([word(start)?, word(start + len)?]);
                }
                start += len;
            }
        }
    }
    let explicit = match mask {
        MaskSpec::Visible(m) => {
            m.f32_only("attention mask")?;
            q.same_device(m, "attention mask")?;
            Some(*m)
        }
        _ => None,
    };
    let ranges = WgpuStorage::upload_u32(ctx, "attention key ranges", &ranges)?;
    // q's workgroup copy is sized by a power of two ≥ head_dim, so head dims share pipelines.
    let spec = Spec::Attention {
        head_dim_max: word(d.head_dim.max(1).next_power_of_two())?,
        v_per_thread: word(d.v_dim.div_ceil(BLOCK).max(1))?,
    };
    let max = ctx.limits.max_compute_workgroups_per_dimension as usize;
    if d.lq > max || d.heads > max {
        return Err(ctx.error(format!(
            "attention over {} queries × {} heads exceeds {max} workgroups per dimension",
            d.lq, d.heads
        )));
    }
    ctx.dispatch(
        Kernel::Attention,
        spec,
        &[
            word(d.lq)?,
            word(d.lk)?,
            word(d.heads)?,
            word(d.kv_heads)?,
            word(d.head_dim)?,
            word(d.v_dim)?,
            d.scale.to_bits(),
            u32::from(explicit.is_some()),
        ],
        &[
            Bind::Whole(&q.buf),
            Bind::Whole(&k.buf),
            Bind::Whole(&v.buf),
            Bind::Whole(&ranges),
            explicit.map_or(Bind::Absent, |m| Bind::Whole(&m.buf)),
            Bind::Whole(&out.buf),
        ],
        [word(d.lq)?, word(d.heads)?, 1],
    )?;
    Ok(out)
}
