//! Matrix products through faer on row-major views (zero-copy), parallel with rayon above a size
//! threshold. bf16 right-hand sides (stored weights) are widened to f32 once per call.

use faer::{Accum, MatMut, MatRef, Par};

/// Below this many multiply-adds a product runs on one thread: the fork/join costs more.
const PARALLEL_MIN_MACS: usize = 1 << 18;

/// Leaves the AVX upper register state clean on every thread faer may have used.
///
/// faer's AVX-512 kernels return with the upper halves of the vector registers dirty; plain SSE
/// code run afterwards on that thread (the softmax, norms and elementwise loops, libm's `expf`)
/// then pays a state-transition penalty on every instruction: measured here, a 16×256×256
/// softmax took 150 ms after a GEMM and 3 ms after `vzeroupper`.
fn clear_upper_state(par: Par) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        unsafe fn zeroupper() {
            std::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            let clear = || {
                // SAFETY: AVX is available (checked above); vzeroupper only clears register state.
                unsafe { zeroupper() }
            };
            if matches!(par, Par::Rayon(_)) {
                rayon::broadcast(|_| clear());
            }
            clear();
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = par;
}

/// The parallelism to use for one product of this size, from outside any rayon task.
pub(crate) fn par_for(m: usize, k: usize, n: usize) -> Par {
    if m.saturating_mul(k).saturating_mul(n) >= PARALLEL_MIN_MACS
        && rayon::current_num_threads() > 1
    {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

/// c[m, n] = a[m, k] · b, with b stored [k, n], or [n, k] when `rhs_transposed` (a torch Linear
/// weight). `accumulate` adds into c instead of overwriting it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_f32(
    c: &mut [f32],
    a: &[f32],
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    rhs_transposed: bool,
    accumulate: bool,
    par: Par,
) {
    debug_assert_eq!(a.len(), m * k);
    debug_assert_eq!(b.len(), k * n);
    debug_assert_eq!(c.len(), m * n);
    if k == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return;
    }
    let ldb = if rhs_transposed { k } else { n };
    matmul_f32_strided(c, n, a, k, b, ldb, m, k, n, rhs_transposed, accumulate, par);
}

/// Same as [`matmul_f32`] on strided row-major views: row `i` of a starts at `a[i * lda]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_f32_strided(
    c: &mut [f32],
    ldc: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    m: usize,
    k: usize,
    n: usize,
    rhs_transposed: bool,
    accumulate: bool,
    par: Par,
) {
    if m == 0 || n == 0 {
        return;
    }
    let a = MatRef::from_row_major_slice_with_stride(a, m, k, lda);
    let b = if rhs_transposed {
        MatRef::from_row_major_slice_with_stride(b, n, k, ldb).transpose()
    } else {
        MatRef::from_row_major_slice_with_stride(b, k, n, ldb)
    };
    // faer 0.24.4's `from_row_major_slice_with_stride_mut` builds a column-major view (it passes
    // the row stride as the column stride); the transposed column-major view is the correct one.
    let c = MatMut::from_column_major_slice_with_stride_mut(c, n, m, ldc).transpose_mut();
    let accum = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer::linalg::matmul::matmul(c, accum, a, b, 1.0f32, par);
    clear_upper_state(par);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_output_rows_are_rows() {
        // c has row stride 3: [x, x, pad, x, x, pad].
        let mut c = vec![-1.0f32; 6];
        let a = [1.0f32, 2.0];
        let b = [3.0f32, 4.0];
        matmul_f32_strided(&mut c, 3, &a, 1, &b, 2, 2, 1, 2, false, false, Par::Seq);
        assert_eq!(c, vec![3.0, 4.0, -1.0, 6.0, 8.0, -1.0]);
    }
}
