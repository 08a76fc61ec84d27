//! The portable bf16 micro-kernel (and the readable statement of what the SIMD ones compute):
//! each product of two bf16 is exact in f32, and is added in f32 in the order `vdpbf16ps`
//! documents (the odd element of a pair, then the even one).

use super::NR;

/// Rows per micro-kernel call.
pub(super) const MR: usize = 4;

/// The f32 value of a bf16 bit pattern.
fn widen(v: u16) -> f32 {
    f32::from_bits(u32::from(v) << 16)
}

/// c[rows, NR] = (load_c ? c : 0) + a · b over `kc` (even) values of k: a is `rows` rows of bf16
/// x, `lda` elements apart; b the [kc/2][NR][2] block of a pair-interleaved panel.
///
/// # Safety
/// `c` addresses `rows` rows of `NR` writable floats `ldc` apart that nothing else accesses
/// during the call.
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn tile(
    rows: usize,
    kc: usize,
    a: &[u16],
    lda: usize,
    b: &[u16],
    c: *mut f32,
    ldc: usize,
    load_c: bool,
) {
    for i in 0..rows {
        let mut acc = [0.0f32; NR];
        // SAFETY: the caller hands over these NR floats of row i exclusively.
        let c_row = unsafe { std::slice::from_raw_parts_mut(c.add(i * ldc), NR) };
        if load_c {
            acc.copy_from_slice(c_row);
        }
        let x = &a[i * lda..][..kc];
        for (pair, w) in x.chunks_exact(2).zip(b.chunks_exact(2 * NR)) {
            let (x0, x1) = (widen(pair[0]), widen(pair[1]));
            for (acc, w) in acc.iter_mut().zip(w.chunks_exact(2)) {
                // Exact products, so `+` here rounds exactly like a fused multiply-add.
                *acc += x1 * widen(w[1]);
                *acc += x0 * widen(w[0]);
            }
        }
        c_row.copy_from_slice(&acc);
    }
}
