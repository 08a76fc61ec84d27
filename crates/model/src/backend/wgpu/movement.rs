//! Data movement: row gathers (embedding lookups, window by window for tables larger than one
//! binding), row scatters, permutes, column slices and concatenations. The copy kernels move
//! 32-bit words, so f32 and i64 (two words) share them; bf16 tensors (only stored weights, moved
//! at load if ever) take a round trip through the host instead of splitting words.

use super::registry::{grid, word, Bind, Kernel, Spec};
use super::WgpuStorage;
use crate::backend::BackendStorage;
use crate::{DType, Error, Result};

/// Words per element of a dtype the copy kernels move (None: not word-sized).
fn words(dtype: DType) -> Option<usize> {
    match dtype {
        DType::F32 => Some(1),
        DType::I64 => Some(2),
        DType::BF16 => None,
    }
}

pub(super) fn index_select_rows(
    table: &WgpuStorage,
    ids: &[usize],
    row_len: usize,
) -> Result<WgpuStorage> {
    let bf16 = match table.dtype {
        DType::F32 => false,
        DType::BF16 => true,
        found => {
            return Err(Error::DType {
                op: "index_select_rows",
                expected: "f32 or bf16",
                found,
            })
        }
    };
    let ctx = table.ctx();
    let out = WgpuStorage::output(ctx, "embedding", ids.len() * row_len, DType::F32)?;
    if ids.is_empty() || row_len == 0 {
        return Ok(out);
    }
    let ids32 = ids.iter().map(|&i| word(i)).collect::<Result<Vec<u32>>>()?;
    let id_buf = WgpuStorage::upload_u32(ctx, "embedding ids", &ids32)?;
    let esize = table.dtype.size_in_bytes() as u64;
    let rows = table.len / row_len;
    let row_bytes = esize * row_len as u64;
    let total = row_bytes * rows as u64;
    let binding = ctx.limits.max_storage_buffer_binding_size;
    let align = u64::from(ctx.limits.min_storage_buffer_offset_alignment);
    let rows_per_window = if total <= binding {
        rows
    } else {
        match (binding.saturating_sub(align) / row_bytes) as usize {
            0 => {
                return Err(ctx.error(format!(
                    "one embedding row of {row_bytes} bytes is above this adapter's \
                     max_storage_buffer_binding_size of {binding} bytes"
                )))
            }
            r => r,
        }
    };
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + rows_per_window).min(rows);
        let start = r0 as u64 * row_bytes;
        let aligned = start / align * align;
        let size = start - aligned + (r1 - r0) as u64 * row_bytes;
        let bind = if rows_per_window == rows {
            Bind::Whole(&table.buf)
        } else {
            Bind::Window(&table.buf, aligned, size)
        };
        // Windows no requested id falls in are skipped.
        if ids.iter().any(|&i| (r0..r1).contains(&i)) {
            ctx.dispatch(
                Kernel::Gather,
                Spec::None,
                &[
                    word(ids.len())?,
                    word(row_len)?,
                    u32::from(bf16),
                    word(r0)?,
                    word(r1)?,
                    word(((start - aligned) / esize) as usize)?,
                ],
                &[Bind::Whole(&id_buf), bind, Bind::Whole(&out.buf)],
                grid(ctx, (ids.len() * row_len) as u64)?,
            )?;
        }
        r0 = r1;
    }
    Ok(out)
}

pub(super) fn scatter_rows(
    target: &WgpuStorage,
    rows: &[usize],
    src: &WgpuStorage,
    row_len: usize,
) -> Result<WgpuStorage> {
    target.f32_only("scatter_rows")?;
    src.f32_only("scatter_rows src")?;
    target.same_device(src, "scatter_rows")?;
    let ctx = target.ctx();
    let out = WgpuStorage::output(ctx, "scatter_rows", target.len, DType::F32)?;
    ctx.copy(&target.buf, 0, &out.buf, 0, 4 * target.len as u64)?;
    if rows.is_empty() || row_len == 0 {
        return Ok(out);
    }
    let rows32 = rows
        .iter()
        .map(|&r| word(r))
        .collect::<Result<Vec<u32>>>()?;
    let row_buf = WgpuStorage::upload_u32(ctx, "scatter rows", &rows32)?;
    ctx.dispatch(
        Kernel::Scatter,
        Spec::None,
        &[word(rows.len())?, word(row_len)?],
        &[
            Bind::Whole(&row_buf),
            Bind::Whole(&src.buf),
            Bind::Whole(&out.buf),
        ],
        grid(ctx, (rows.len() * row_len) as u64)?,
    )?;
    Ok(out)
}

/// Rank the permute kernel takes (its parameter block has 8 dims), counting i64's word axis.
const MAX_RANK: usize = 8;

pub(super) fn permute(x: &WgpuStorage, dims: &[usize], perm: &[usize]) -> Result<WgpuStorage> {
    let Some(w) = words(x.dtype) else {
        return x.uploaded(x.to_cpu()?.permute(dims, perm)?);
    };
    // An i64 element is two words: one more, innermost, axis that stays in place.
    let mut dims = dims.to_vec();
    let mut perm = perm.to_vec();
    if w == 2 {
        perm.push(dims.len());
        dims.push(2);
    }
    let rank = dims.len();
    if rank > MAX_RANK {
        return Err(x.ctx().error(format!(
            "permute of rank {rank} (the kernel takes up to {MAX_RANK})"
        )));
    }
    let mut strides = vec![1usize; rank];
    for i in (0..rank.saturating_sub(1)).rev() {
        strides[i] = strides[i + 1] * dims[i + 1];
    }
    let n: usize = dims.iter().product();
    let ctx = x.ctx();
    let out = WgpuStorage::output(ctx, "permute", x.len, x.dtype)?;
    if n == 0 {
        return Ok(out);
    }
    let mut params = vec![0u32; 2 + 2 * MAX_RANK];
    params[0] = word(n)?;
    params[1] = word(rank)?;
    for (a, &p) in perm.iter().enumerate() {
        params[2 + a] = word(dims[p])?;
        params[2 + MAX_RANK + a] = word(strides[p])?;
    }
    ctx.dispatch(
        Kernel::Permute,
        Spec::None,
        &params,
        &[Bind::Whole(&x.buf), Bind::Whole(&out.buf)],
        grid(ctx, n as u64)?,
    )?;
    Ok(out)
}

/// Records dst[r, dst_off..+len] = src[r, src_off..+len] over `rows` rows, in words.
#[allow(clippy::too_many_arguments)]
fn strided_copy(
    src: &WgpuStorage,
    dst: &WgpuStorage,
    rows: usize,
    len: usize,
    src_stride: usize,
    src_off: usize,
    dst_stride: usize,
    dst_off: usize,
) -> Result<()> {
    if rows * len == 0 {
        return Ok(());
    }
    let ctx = src.ctx();
    ctx.dispatch(
        Kernel::StridedCopy,
        Spec::None,
        &[
            word(rows)?,
            word(len)?,
            word(src_stride)?,
            word(src_off)?,
            word(dst_stride)?,
            word(dst_off)?,
        ],
        &[Bind::Whole(&src.buf), Bind::Whole(&dst.buf)],
        grid(ctx, (rows * len) as u64)?,
    )
}

pub(super) fn narrow_last(
    x: &WgpuStorage,
    row_len: usize,
    start: usize,
    len: usize,
) -> Result<WgpuStorage> {
    let Some(w) = words(x.dtype) else {
        return x.uploaded(x.to_cpu()?.narrow_last(row_len, start, len)?);
    };
    let rows = x.len.checked_div(row_len).unwrap_or(0);
    let ctx = x.ctx();
    let out = WgpuStorage::output(ctx, "narrow", rows * len, x.dtype)?;
    strided_copy(x, &out, rows, w * len, w * row_len, w * start, w * len, 0)?;
    Ok(out)
}

pub(super) fn cat_last(
    first: &WgpuStorage,
    rest: &[&WgpuStorage],
    row_lens: &[usize],
) -> Result<WgpuStorage> {
    let parts: Vec<&WgpuStorage> = std::iter::once(first).chain(rest.iter().copied()).collect();
    for p in &parts {
        p.f32_only("cat")?;
        first.same_device(p, "cat")?;
    }
    let rows = match row_lens.first() {
        Some(&l) if l > 0 => first.len / l,
        _ => 0,
    };
    let total: usize = row_lens.iter().sum();
    let ctx = first.ctx();
    let out = WgpuStorage::output(ctx, "cat", rows * total, DType::F32)?;
    let mut offset = 0;
    for (p, &l) in parts.iter().zip(row_lens) {
        strided_copy(p, &out, rows, l, l, 0, total, offset)?;
        offset += l;
    }
    Ok(out)
}

pub(super) fn cat_rows(first: &WgpuStorage, rest: &[&WgpuStorage]) -> Result<WgpuStorage> {
    let parts: Vec<&WgpuStorage> = std::iter::once(first).chain(rest.iter().copied()).collect();
    let dtype = if first.dtype == DType::I64 {
        DType::I64
    } else {
        DType::F32
    };
    for p in &parts {
        first.same_device(p, "cat")?;
    }
    // As the CPU backend: i64 parts stay i64, anything else is concatenated as f32.
    let parts = parts
        .into_iter()
        .map(|p| match (dtype, p.dtype) {
            (DType::I64, DType::I64) | (DType::F32, DType::F32) => Ok(p.clone()),
            (DType::F32, _) => p.to_dtype(DType::F32),
            (_, found) => Err(Error::DType {
                op: "to_i64_vec",
                expected: "i64",
                found,
            }),
        })
        .collect::<Result<Vec<_>>>()?;
    let len: usize = parts.iter().map(|p| p.len).sum();
    let ctx = first.ctx();
    let out = WgpuStorage::output(ctx, "cat", len, dtype)?;
    let esize = dtype.size_in_bytes() as u64;
    let mut offset = 0u64;
    for p in &parts {
        let bytes = esize * p.len as u64;
        ctx.copy(&p.buf, 0, &out.buf, offset, bytes)?;
        offset += bytes;
    }
    Ok(out)
}
