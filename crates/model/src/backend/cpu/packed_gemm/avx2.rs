//! The AVX2+FMA micro-kernel: MR = 6 rows × 16 columns (12 ymm accumulators, 2 for the panel
//! row, 1 broadcast: 15 of the 16 ymm registers), swept across the 48-wide panel.

use super::{Prefetch, NR};
use std::arch::x86_64::*;

/// Rows per micro-kernel call (the x packing height for this kernel).
pub(super) const MR: usize = 6;

/// c[rows, NR] = (load_c ? c : 0) + (a · b), with a packed [kc][rows] and b a [kc][NR] panel slice
/// (the block's product summed from zero, then added),
/// pulling the `prefetch` lines into L2 on the way.
///
/// # Safety
/// AVX2 and FMA must be available; `a` holds `kc·rows` floats, `b` `kc·NR`, and `c` addresses
/// `rows` rows of `NR` writable floats `ldc` apart. `1 ≤ rows ≤ MR`.
#[target_feature(enable = "avx2,fma")]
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
    for col in (0..NR).step_by(16) {
        // The first sweep issues the prefetches.
        let prefetch = if col == 0 { prefetch } else { Prefetch::NONE };
        let (b, c) = (b.add(col), c.add(col));
        match rows {
            6 => tile_rows::<6>(kc, a, b, c, ldc, load_c, prefetch),
            5 => tile_rows::<5>(kc, a, b, c, ldc, load_c, prefetch),
            4 => tile_rows::<4>(kc, a, b, c, ldc, load_c, prefetch),
            3 => tile_rows::<3>(kc, a, b, c, ldc, load_c, prefetch),
            2 => tile_rows::<2>(kc, a, b, c, ldc, load_c, prefetch),
            _ => tile_rows::<1>(kc, a, b, c, ldc, load_c, prefetch),
        }
    }
}

/// Columns [0, 16) of the panel slice `b` (row stride NR) into `c`.
#[target_feature(enable = "avx2,fma")]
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
    // Blocked accumulation, as in the AVX-512 kernel: the block's sum, then c + sum.
    let mut acc = [[_mm256_setzero_ps(); 2]; ROWS];
    let (mut a, mut b) = (a, b);
    let (mut line, mut lines_left) = (prefetch.start, prefetch.lines);
    for p in 0..kc {
        // Spread the next block's DRAM reads over this block's arithmetic.
        if p % 4 == 0 {
            for _ in 0..prefetch.per_step.min(lines_left) {
                _mm_prefetch::<_MM_HINT_T1>(line.cast());
                line = line.wrapping_add(64);
                lines_left -= 1;
            }
        }
        let (b0, b1) = (_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8)));
        for (i, row) in acc.iter_mut().enumerate() {
            let ai = _mm256_set1_ps(*a.add(i));
            row[0] = _mm256_fmadd_ps(ai, b0, row[0]);
            row[1] = _mm256_fmadd_ps(ai, b1, row[1]);
        }
        a = a.add(ROWS);
        b = b.add(NR);
    }
    for (i, row) in acc.iter().enumerate() {
        for (h, v) in row.iter().enumerate() {
            let dst = c.add(i * ldc + 8 * h);
            let v = if load_c {
                _mm256_add_ps(_mm256_loadu_ps(dst), *v)
            } else {
                *v
            };
            _mm256_storeu_ps(dst, v);
        }
    }
}
