//! The AVX-512F micro-kernel: MR = 8 rows × one whole 48-wide panel, 24 zmm accumulators.
//!
//! Per k: 3 aligned loads of the panel row, then for each of the 8 rows one broadcast of x and 3
//! FMAs. 24 independent accumulators cover the 4-cycle FMA latency on both FMA ports, and the
//! 11 loads per 24 FMAs stay under the 2 loads/cycle the core sustains.

use super::{Prefetch, NR};
use std::arch::x86_64::*;

/// Rows per micro-kernel call (the x packing height for this kernel).
pub(super) const MR: usize = 8;
const NV: usize = NR / 16;

/// c[rows, NR] = (load_c ? c : 0) + (a · b), with a packed [kc][rows] and b a [kc][NR] panel slice
/// (the block's product summed from zero, then added),
/// pulling the `prefetch` lines into L2 on the way.
///
/// # Safety
/// AVX-512F must be available; `a` holds `kc·rows` floats, `b` `kc·NR`, and `c` addresses `rows`
/// rows of `NR` writable floats `ldc` apart. `1 ≤ rows ≤ MR`.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn tile(
    rows: usize,
    kc: usize,
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
    prefetch: Prefetch,
) {
    // One instantiation per row count, so the tail block of M keeps its accumulators in registers.
    match rows {
        8 => tile_rows::<8>(kc, a, b, c, ldc, load_c, prefetch),
        7 => tile_rows::<7>(kc, a, b, c, ldc, load_c, prefetch),
        6 => tile_rows::<6>(kc, a, b, c, ldc, load_c, prefetch),
        5 => tile_rows::<5>(kc, a, b, c, ldc, load_c, prefetch),
        4 => tile_rows::<4>(kc, a, b, c, ldc, load_c, prefetch),
        3 => tile_rows::<3>(kc, a, b, c, ldc, load_c, prefetch),
        2 => tile_rows::<2>(kc, a, b, c, ldc, load_c, prefetch),
        _ => tile_rows::<1>(kc, a, b, c, ldc, load_c, prefetch),
    }
}

#[target_feature(enable = "avx512f")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_rows<const ROWS: usize>(
    kc: usize,
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
    prefetch: Prefetch,
) {
    // This K block's sum starts from zero and is added to c at the end (blocked accumulation:
    // rounding grows with KC plus the block count, not with K).
    let mut acc = [[_mm512_setzero_ps(); NV]; ROWS];
    let (mut a, mut b) = (a, b);
    // acc += x[:, k] ⊗ w[k, :] for the next k.
    macro_rules! step {
        () => {
            let mut bv = [_mm512_setzero_ps(); NV];
            for (j, v) in bv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(b.add(16 * j));
            }
            for (i, row) in acc.iter_mut().enumerate() {
                let ai = _mm512_set1_ps(*a.add(i));
                for (v, bj) in row.iter_mut().zip(&bv) {
                    *v = _mm512_fmadd_ps(ai, *bj, *v);
                }
            }
            a = a.add(ROWS);
            b = b.add(NR);
        };
    }
    let (mut line, mut lines_left) = (prefetch.start, prefetch.lines);
    for _ in 0..kc / 4 {
        // Spread the next block's DRAM reads over this block's arithmetic.
        for _ in 0..prefetch.per_step.min(lines_left) {
            _mm_prefetch::<_MM_HINT_T1>(line.cast());
            line = line.wrapping_add(64);
            lines_left -= 1;
        }
        step!();
        step!();
        step!();
        step!();
    }
    for _ in 0..kc % 4 {
        step!();
    }
    for (i, row) in acc.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let dst = c.add(i * ldc + 16 * j);
            let v = if load_c {
                _mm512_add_ps(_mm512_loadu_ps(dst), *v)
            } else {
                *v
            };
            _mm512_storeu_ps(dst, v);
        }
    }
}
