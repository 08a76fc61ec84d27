//! The portable micro-kernel for CPUs without AVX2/AVX-512 (and the readable statement of what
//! the SIMD kernels compute). `mul_add` keeps the rounding of the FMA kernels, so all three give
//! bit-identical results; on aarch64 it vectorises to `fmla`.

use super::NR;

/// Rows per micro-kernel call (the x packing height for this kernel).
pub(super) const MR: usize = 4;

/// c[rows, NR] = (load_c ? c : 0) + (a · b), with a packed [kc][rows] and b a [kc][NR] panel slice.
///
/// # Safety
/// `c` addresses `rows` rows of `NR` writable floats `ldc` apart that nothing else accesses
/// during the call.
pub(super) unsafe fn tile(
    rows: usize,
    kc: usize,
    a: &[f32],
    b: &[f32],
    c: *mut f32,
    ldc: usize,
    load_c: bool,
) {
    for i in 0..rows {
        // The block's sum from zero, then added to c (blocked accumulation).
        let mut acc = [0.0f32; NR];
        // SAFETY: the caller hands over these NR floats of row i exclusively.
        let c_row = unsafe { std::slice::from_raw_parts_mut(c.add(i * ldc), NR) };
        for p in 0..kc {
            let x = a[p * rows + i];
            for (acc, w) in acc.iter_mut().zip(&b[p * NR..][..NR]) {
                *acc = x.mul_add(*w, *acc);
            }
        }
        if load_c {
            c_row.iter_mut().zip(&acc).for_each(|(c, a)| *c += a);
        } else {
            c_row.copy_from_slice(&acc);
        }
    }
}
