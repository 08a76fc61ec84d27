//! The AVX-512-BF16 micro-kernel: 8 rows × one 48-wide panel, 24 zmm f32 accumulators.
//!
//! Per pair of k: 3 loads of the panel's pair row (16 columns × 2 bf16 each), then for each row
//! one broadcast of x's bf16 pair and 3 `vdpbf16ps` (two multiply-adds per lane each).

use super::{Prefetch, NR};
use std::arch::x86_64::*;

/// Rows per micro-kernel call.
pub(super) const MR: usize = 8;
const NV: usize = NR / 16;

/// c[rows, NR] = (load_c ? c : 0) + a · b over `kc` (even) values of k: a is `rows` rows of bf16
/// x, `lda` elements apart; b the [kc/2][NR][2] block of a pair-interleaved panel. On the way,
/// `prefetch.per_step` of the `prefetch` lines (the next weight block's) per k pair into L2.
///
/// # Safety
/// AVX-512F and AVX-512-BF16 are available; `a` addresses `rows` rows of `kc` bf16 `lda` apart,
/// `b` `kc·NR` bf16, `c` `rows` rows of `NR` writable f32 `ldc` apart. `1 ≤ rows ≤ MR`.
#[target_feature(enable = "avx512f,avx512bf16")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn tile(
    rows: usize,
    kc: usize,
    a: *const u16,
    lda: usize,
    b: *const u16,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
    prefetch: Prefetch,
) {
    match rows {
        8 => tile_rows::<8>(kc, a, lda, b, c, ldc, load_c, prefetch),
        7 => tile_rows::<7>(kc, a, lda, b, c, ldc, load_c, prefetch),
        6 => tile_rows::<6>(kc, a, lda, b, c, ldc, load_c, prefetch),
        5 => tile_rows::<5>(kc, a, lda, b, c, ldc, load_c, prefetch),
        4 => tile_rows::<4>(kc, a, lda, b, c, ldc, load_c, prefetch),
        3 => tile_rows::<3>(kc, a, lda, b, c, ldc, load_c, prefetch),
        2 => tile_rows::<2>(kc, a, lda, b, c, ldc, load_c, prefetch),
        _ => tile_rows::<1>(kc, a, lda, b, c, ldc, load_c, prefetch),
    }
}

#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_rows<const ROWS: usize>(
    kc: usize,
    a: *const u16,
    lda: usize,
    b: *const u16,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
    prefetch: Prefetch,
) {
    let mut acc = [[_mm512_setzero_ps(); NV]; ROWS];
    if load_c {
        for (i, row) in acc.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(c.add(i * ldc + 16 * j));
            }
        }
    }
    let mut rows = [a; ROWS];
    for (i, r) in rows.iter_mut().enumerate() {
        *r = a.add(i * lda);
    }
    let mut b = b;
    let (mut line, mut lines_left) = (prefetch.start, prefetch.lines);
    for _ in 0..kc / 2 {
        // A hint only: `wrapping_add` and never dereferenced, so any address is fine.
        for _ in 0..prefetch.per_step.min(lines_left) {
            _mm_prefetch::<_MM_HINT_T1>(line.cast());
            line = line.wrapping_add(64);
            lines_left -= 1;
        }
        let mut bv = [_mm512_setzero_si512(); NV];
        for (j, v) in bv.iter_mut().enumerate() {
            *v = _mm512_loadu_si512(b.add(32 * j).cast());
        }
        for (row, r) in acc.iter_mut().zip(rows.iter_mut()) {
            // The bf16 pair (x[k], x[k+1]) of this row in every 32-bit lane.
            let ai: __m512bh =
                std::mem::transmute(_mm512_set1_epi32(r.cast::<i32>().read_unaligned()));
            for (v, bj) in row.iter_mut().zip(&bv) {
                *v = _mm512_dpbf16_ps(*v, ai, std::mem::transmute::<__m512i, __m512bh>(*bj));
            }
            *r = r.add(2);
        }
        b = b.add(2 * NR);
    }
    for (i, row) in acc.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            _mm512_storeu_ps(c.add(i * ldc + 16 * j), *v);
        }
    }
}
