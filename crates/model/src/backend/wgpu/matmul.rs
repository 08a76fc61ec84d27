//! Batched matmul and linear layers on the register-blocked GEMM kernel. A shared weight
//! [N, K] larger than one storage binding (an embedding table tied to the LM head, say) is bound
//! in windows of whole rows, each dispatch computing its columns of the output.

use super::registry::{word, Bind, Kernel, Spec, WeightFormat};
use super::WgpuStorage;
use crate::backend::MatmulDims;
use crate::{DType, Error, Result};

/// The output tile of one workgroup (16×16 threads, 4×4 each).
const TILE: usize = 64;

pub(super) fn matmul(
    a: &WgpuStorage,
    b: &WgpuStorage,
    bias: Option<&WgpuStorage>,
    d: MatmulDims,
) -> Result<WgpuStorage> {
    a.f32_only("matmul (lhs)")?;
    a.same_device(b, "matmul")?;
    let format = match b.dtype {
        DType::F32 => WeightFormat::F32,
        DType::BF16 => WeightFormat::Bf16,
        found => {
            return Err(Error::DType {
                op: "matmul (rhs)",
                expected: "f32 or bf16",
                found,
            })
        }
    };
    if let Some(bias) = bias {
        bias.f32_only("linear (bias)")?;
        a.same_device(bias, "linear (bias)")?;
    }
    let ctx = a.ctx();
    let out = WgpuStorage::output(ctx, "matmul", d.batch * d.m * d.n, DType::F32)?;
    if d.batch * d.m * d.n == 0 {
        return Ok(out);
    }
    let max = ctx.limits.max_compute_workgroups_per_dimension as usize;
    if d.batch > max || d.m.div_ceil(TILE) > max {
        return Err(ctx.error(format!(
            "matmul of batch {} × {} rows exceeds {max} workgroups per dimension",
            d.batch, d.m
        )));
    }
    let esize = b.dtype.size_in_bytes() as u64;
    let b_bytes = esize * b.len as u64;
    let binding = ctx.limits.max_storage_buffer_binding_size;
    let align = u64::from(ctx.limits.min_storage_buffer_offset_alignment);
    // Whole rows of B per window: all of B when it fits one binding.
    let windowed = d.rhs_transposed && d.rhs_shared && b_bytes > binding;
    let row_bytes = esize * d.k as u64;
    let rows_per_window = if windowed {
        let rows = binding.saturating_sub(align) / row_bytes.max(1);
        if rows == 0 {
            return Err(ctx.error(format!(
                "one row of a [{}, {}] weight ({row_bytes} bytes) is above this adapter's \
                 max_storage_buffer_binding_size of {binding} bytes",
                d.n, d.k
            )));
        }
        rows as usize
    } else {
        d.n
    };
    let mut n0 = 0;
    while n0 < d.n {
        let n_count = rows_per_window.min(d.n - n0);
        let (b_bind, b_base) = if windowed {
            let start = n0 as u64 * row_bytes;
            let aligned = start / align * align;
            let size = (start - aligned + n_count as u64 * row_bytes).min(b_bytes - aligned);
            (
                Bind::Window(&b.buf, aligned, size),
                (start - aligned) / esize,
            )
        } else {
            (Bind::Whole(&b.buf), 0)
        };
        let b_batch_stride = if d.rhs_shared { 0 } else { d.k * d.n };
        ctx.dispatch(
            Kernel::Gemm,
            Spec::Gemm(format, d.k.is_multiple_of(4)),
            &[
                word(d.m)?,
                word(d.n)?,
                word(d.k)?,
                word(d.m * d.k)?,
                word(b_batch_stride)?,
                u32::from(d.rhs_transposed),
                u32::from(bias.is_some()),
                word(n0)?,
                word(n_count)?,
                word(b_base as usize)?,
            ],
            &[
                Bind::Whole(&a.buf),
                b_bind,
                bias.map_or(Bind::Absent, |b| Bind::Whole(&b.buf)),
                Bind::Whole(&out.buf),
            ],
            [
                word(n_count.div_ceil(TILE))?,
                word(d.m.div_ceil(TILE))?,
                word(d.batch)?,
            ],
        )?;
        n0 += n_count;
    }
    Ok(out)
}
