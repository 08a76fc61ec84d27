//! Register-only throughput loops: the peak multiply-add rate of each kernel family on this CPU,
//! measured (not taken from a datasheet), so a benchmark can say what fraction of it a stage
//! reaches. Each loop keeps its operands in registers (no memory traffic), with enough
//! independent accumulators to cover the instruction latency.

use super::packed_gemm::bf16_compute::Bf16Kernel;
use std::time::Instant;

/// Which instruction stream [`gflops`] measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PeakKind {
    /// AVX-512F `vfmadd231ps` (f32, 32 FLOP per instruction).
    F32Avx512,
    /// AVX2 + FMA `vfmadd231ps` on ymm (f32, 16 FLOP per instruction): the ceiling of CPUs
    /// without AVX-512 (e.g. the AMD EPYC VMs CI and benchmarks may land on).
    F32Avx2,
    /// AMX `tdpbf16ps` on three C tiles (16·16·32·2 FLOP per instruction).
    Bf16Amx,
    /// AVX-512-BF16 `vdpbf16ps` (64 FLOP per instruction).
    Bf16Avx512,
}

/// FLOP/s (in GFLOP/s) of `kind` on one thread for about `ms` milliseconds, or None where this
/// CPU lacks it.
pub(crate) fn gflops_one_thread(kind: PeakKind, ms: u64) -> Option<f64> {
    let available = match kind {
        #[cfg(target_arch = "x86_64")]
        PeakKind::F32Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
        #[cfg(target_arch = "x86_64")]
        PeakKind::F32Avx2 => {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        PeakKind::Bf16Amx => Bf16Kernel::Amx.is_available(),
        PeakKind::Bf16Avx512 => Bf16Kernel::Avx512Bf16.is_available(),
        #[allow(unreachable_patterns)]
        _ => false,
    };
    if !available {
        return None;
    }
    let budget = std::time::Duration::from_millis(ms);
    let start = Instant::now();
    // Blocks of a fixed size until the time is spent; the best block rate counts (a time slice
    // lost to a neighbour lowers one block, not the result).
    let mut best = 0.0f64;
    while start.elapsed() < budget {
        let t = Instant::now();
        let f = run_block(kind);
        best = best.max(f / t.elapsed().as_secs_f64());
    }
    Some(best / 1e9)
}

/// The peak over `threads` rayon workers at once (sum of their best block rates).
pub(crate) fn gflops(kind: PeakKind, threads: usize, ms: u64) -> Option<f64> {
    let threads = threads.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .ok()?;
    let rates: Vec<Option<f64>> = pool.broadcast(|_| gflops_one_thread(kind, ms));
    rates.into_iter().sum()
}

/// One block of the loop; returns the FLOPs it did.
fn run_block(kind: PeakKind) -> f64 {
    const ITERS: u64 = 1 << 16;
    match kind {
        #[cfg(target_arch = "x86_64")]
        PeakKind::F32Avx512 => {
            // SAFETY: AVX-512F was checked by the caller.
            unsafe { fma_loop(ITERS) };
            (ITERS * 16 * 32) as f64
        }
        #[cfg(target_arch = "x86_64")]
        PeakKind::F32Avx2 => {
            // SAFETY: AVX2 and FMA were checked by the caller.
            unsafe { fma_loop_avx2(ITERS) };
            (ITERS * 12 * 16) as f64
        }
        #[cfg(target_arch = "x86_64")]
        PeakKind::Bf16Avx512 => {
            // SAFETY: AVX-512-BF16 was checked by the caller.
            unsafe { dpbf16_loop(ITERS) };
            (ITERS * 16 * 64) as f64
        }
        #[cfg(target_arch = "x86_64")]
        PeakKind::Bf16Amx => {
            let iters = ITERS / 16;
            // SAFETY: AMX was detected and permitted by the caller.
            unsafe { super::packed_gemm::bf16_compute::amx_peak_loop(iters) };
            (iters * 3 * 16 * 16 * 32 * 2) as f64
        }
        #[allow(unreachable_patterns)]
        _ => 0.0,
    }
}

/// 16 independent FMA chains per iteration.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_loop(iters: u64) {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(0.0); 16];
    let (a, b) = (_mm512_set1_ps(0.999_9), _mm512_set1_ps(1e-7));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    std::hint::black_box(acc);
}

/// 12 independent FMA chains per iteration (of the 16 ymm registers; 2 hold the operands).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop_avx2(iters: u64) {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_set1_ps(0.0); 12];
    let (a, b) = (_mm256_set1_ps(0.999_9), _mm256_set1_ps(1e-7));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    std::hint::black_box(acc);
}

/// 16 independent `vdpbf16ps` chains per iteration.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn dpbf16_loop(iters: u64) {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(0.0); 16];
    let a: __m512bh = std::mem::transmute(_mm512_set1_epi16(0x3f80));
    let b: __m512bh = std::mem::transmute(_mm512_set1_epi16(0x3380));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_dpbf16_ps(*v, a, b);
        }
    }
    std::hint::black_box(acc);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_f32_ceiling_of_this_cpu_is_measured() {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            let got = gflops_one_thread(PeakKind::F32Avx2, 20);
            assert_eq!(got.is_some(), avx2);
            if let Some(g) = got {
                assert!(g > 1.0, "AVX2 FMA peak {g} GFLOP/s");
            }
            let avx512 = std::arch::is_x86_feature_detected!("avx512f");
            assert_eq!(gflops_one_thread(PeakKind::F32Avx512, 20).is_some(), avx512);
        }
    }
}
