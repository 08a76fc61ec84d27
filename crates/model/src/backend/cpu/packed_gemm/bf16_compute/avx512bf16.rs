//! The AVX-512-BF16 micro-kernel: 8 rows × one 48-wide panel, 24 zmm f32 accumulators.
//!
//! Per pair of k: 3 loads of the panel's pair row (16 columns × 2 bf16 each), then for each row
//! one broadcast of x's bf16 pair and 3 `vdpbf16ps` (two multiply-adds per lane each).

use super::NR;
use std::arch::x86_64::*;

/// Rows per micro-kernel call.
pub(super) const MR: usize = 8;
const NV: usize = NR / 16;

/// c[rows, NR] = (load_c ? c : 0) + a · b over `kc` (even) values of k: a is `rows` rows of bf16
/// x, `lda` elements apart; b the [kc/2][NR][2] block of a pair-interleaved panel.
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
) {
    match rows {
        8 => tile_rows::<8>(kc, a, lda, b, c, ldc, load_c),
        7 => tile_rows::<7>(kc, a, lda, b, c, ldc, load_c),
        6 => tile_rows::<6>(kc, a, lda, b, c, ldc, load_c),
        5 => tile_rows::<5>(kc, a, lda, b, c, ldc, load_c),
        4 => tile_rows::<4>(kc, a, lda, b, c, ldc, load_c),
        3 => tile_rows::<3>(kc, a, lda, b, c, ldc, load_c),
        2 => tile_rows::<2>(kc, a, lda, b, c, ldc, load_c),
        _ => tile_rows::<1>(kc, a, lda, b, c, ldc, load_c),
    }
}

#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
unsafe fn tile_rows<const ROWS: usize>(
    kc: usize,
    a: *const u16,
    lda: usize,
    b: *const u16,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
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
    for _ in 0..kc / 2 {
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
