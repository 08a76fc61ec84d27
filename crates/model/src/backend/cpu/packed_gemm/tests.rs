//! The packed GEMM against the f64 reference (`backend::reference::matmul`), the kernels against
//! each other, thread counts against each other, and the vector state it leaves behind.

use super::*;
use crate::backend::reference;
use crate::rng::SeededRng;

/// x [m, k] with unit entries and W [n, k] scaled like a trained layer (std 1/√k), so outputs
/// are O(1) and a relative tolerance is meaningful.
fn inputs(m: usize, k: usize, n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = SeededRng::new(seed);
    let x = rng.normal_f32(m * k);
    let scale = 1.0 / (k.max(1) as f32).sqrt();
    let w = rng
        .normal_f32(n * k)
        .into_iter()
        .map(|v| v * scale)
        .collect();
    (x, w)
}

#[track_caller]
fn assert_rel_close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / w.abs().max(1.0);
        assert!(
            err <= 1e-4,
            "{what}: element {i} is {g}, reference {w} (relative error {err:.2e})"
        );
    }
}

fn run(kernel: Kernel, x: &[f32], m: usize, w: &PackedWeight) -> Vec<f32> {
    let mut out = vec![f32::NAN; m * w.n()];
    gemm_packed_with(kernel, x, m, w, &mut out, false).expect("gemm");
    out
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

/// Odd M (tails of every kernel height), K across the KC block edges, N across panel edges.
const SHAPES: &[(usize, usize, usize)] = &[
    (1, 1, 1),
    (1, 64, 48),
    (3, 7, 5),
    (17, 255, 47),
    (63, 256, 49),
    (65, 257, 96),
    (100, 600, 97),
    (612, 300, 50),
    (100, 513, 200),
    (7, 1024, 1),
    (64, 3, 145),
];

#[test]
fn matches_the_f64_reference_on_odd_shapes() {
    for &(m, k, n) in SHAPES {
        let (x, w) = inputs(m, k, n, (m * 131 + k * 7 + n) as u64);
        let want = reference::matmul(&x, &w, m, k, n, true);
        let packed = PackedWeight::from_f32(&w, n, k).expect("pack");
        assert_rel_close(
            &format!("{m}x{k}x{n}"),
            &run(Kernel::detect(), &x, m, &packed),
            &want,
        );
    }
}

#[test]
fn every_kernel_gives_the_same_bits() {
    // Same summation order and one rounding per FMA everywhere: the kernels agree exactly.
    let kernels: Vec<Kernel> = [Kernel::Avx512, Kernel::Avx2, Kernel::Scalar]
        .into_iter()
        .filter(|k| k.is_available())
        .collect();
    for &(m, k, n) in SHAPES {
        let (x, w) = inputs(m, k, n, 7);
        let packed = PackedWeight::from_f32(&w, n, k).expect("pack");
        let scalar = run(Kernel::Scalar, &x, m, &packed);
        for &kernel in &kernels {
            let got = run(kernel, &x, m, &packed);
            assert!(
                got.iter()
                    .zip(&scalar)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{kernel:?} differs from Scalar at {m}x{k}x{n}"
            );
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // Shapes large enough to be split (rows and panels), with ragged edges.
    for &(m, k, n) in &[
        (612, 300, 1000),
        (100, 1030, 500),
        (17, 2048, 97),
        (3, 600, 5000),
        (1000, 64, 60),
    ] {
        let (x, w) = inputs(m, k, n, 11);
        let packed = PackedWeight::from_f32(&w, n, k).expect("pack");
        let results: Vec<Vec<f32>> = [1, 2, 3]
            .iter()
            .map(|&t| pool(t).install(|| run(Kernel::detect(), &x, m, &packed)))
            .collect();
        for (t, r) in results.iter().enumerate().skip(1) {
            assert!(
                r.iter()
                    .zip(&results[0])
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{m}x{k}x{n}: {} threads differ from 1",
                t + 1
            );
        }
        assert_rel_close(
            &format!("{m}x{k}x{n}"),
            &results[0],
            &reference::matmul(&x, &w, m, k, n, true),
        );
    }
}

#[test]
fn accumulate_adds_to_the_output() {
    for &(m, k, n) in &[(5, 300, 50), (100, 64, 96), (33, 0, 7)] {
        let (x, w) = inputs(m, k, n, 3);
        let start: Vec<f32> = SeededRng::new(4).normal_f32(m * n);
        let mut out = start.clone();
        gemm_packed(
            &x,
            m,
            &PackedWeight::from_f32(&w, n, k).expect("pack"),
            &mut out,
            true,
        )
        .expect("gemm");
        let want: Vec<f32> = reference::matmul(&x, &w, m, k, n, true)
            .iter()
            .zip(&start)
            .map(|(p, s)| p + s)
            .collect();
        assert_rel_close(&format!("accumulate {m}x{k}x{n}"), &out, &want);
    }
    // K = 0 without accumulating is a zero product.
    let mut out = vec![1.0f32; 6];
    gemm_packed(
        &[],
        2,
        &PackedWeight::from_f32(&[], 3, 0).expect("pack"),
        &mut out,
        false,
    )
    .expect("gemm");
    assert_eq!(out, vec![0.0; 6]);
}

#[test]
fn bf16_weights_are_widened_exactly() {
    for &(m, k, n) in &[(9, 40, 17), (100, 600, 97), (612, 257, 50)] {
        let (x, w) = inputs(m, k, n, 5);
        let w16: Vec<bf16> = w.iter().map(|&v| bf16::from_f32(v)).collect();
        let widened: Vec<f32> = w16.iter().map(|v| v.to_f32()).collect();
        let from_bf16 = run(
            Kernel::detect(),
            &x,
            m,
            &PackedWeight::from_bf16(&w16, n, k).expect("pack"),
        );
        let from_f32 = run(
            Kernel::detect(),
            &x,
            m,
            &PackedWeight::from_f32(&widened, n, k).expect("pack"),
        );
        assert!(
            from_bf16
                .iter()
                .zip(&from_f32)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "bf16 {m}x{k}x{n}"
        );
        assert_rel_close(
            &format!("bf16 {m}x{k}x{n}"),
            &from_bf16,
            &reference::matmul(&x, &widened, m, k, n, true),
        );
    }
}

#[test]
fn packing_round_trips() {
    let (n, k) = (97, 33);
    let (_, w) = inputs(1, k, n, 9);
    let packed = PackedWeight::from_f32(&w, n, k).expect("pack");
    assert_eq!(packed.to_f32_row_major(), w);
    assert_eq!(packed.to_bf16_row_major(), None);
    let mut row = vec![0.0; k];
    packed.row_into(50, &mut row);
    assert_eq!(row, w[50 * k..51 * k]);
    let w16: Vec<bf16> = w.iter().map(|&v| bf16::from_f32(v)).collect();
    let packed = PackedWeight::from_bf16(&w16, n, k).expect("pack");
    assert_eq!(packed.to_bf16_row_major(), Some(w16.clone()));
    assert_eq!(packed.dtype(), DType::BF16);
    packed.row_into(96, &mut row);
    assert!(row
        .iter()
        .zip(&w16[96 * k..])
        .all(|(a, b)| *a == b.to_f32()));
}

#[test]
fn mismatched_lengths_are_errors() {
    assert!(PackedWeight::from_f32(&[0.0; 10], 3, 4).is_err());
    let w = PackedWeight::from_f32(&[0.0; 12], 3, 4).expect("pack");
    assert!(gemm_packed(&[0.0; 7], 2, &w, &mut [0.0; 6], false).is_err());
    assert!(gemm_packed(&[0.0; 8], 2, &w, &mut [0.0; 5], false).is_err());
}

#[test]
fn the_plan_covers_every_block_once() {
    for &(m, n, threads) in &[
        (100usize, 6144usize, 2usize),
        (612, 6144, 2),
        (1, 10, 2),
        (5000, 50, 2),
        (100, 3072, 1),
        (2000, 4096, 16),
    ] {
        let mr = 8;
        let mut hits = vec![0u8; m * n.div_ceil(NR)];
        for t in plan(m, n, mr, threads) {
            assert!(
                t.rows.start % mr == 0 && !t.rows.is_empty() && !t.panels.is_empty(),
                "{t:?}"
            );
            for r in t.rows.clone() {
                for p in t.panels.clone() {
                    hits[r * n.div_ceil(NR) + p] += 1;
                }
            }
        }
        assert!(hits.iter().all(|&h| h == 1), "{m}x{n} on {threads} threads");
    }
}

/// The processor's XINUSE bitmap (`xgetbv` with ecx = 1): which register state components are
/// not in their initial state. Bit 2 is the upper halves of ymm0-15, bit 6 those of zmm0-15.
/// `None` where the CPU cannot report it.
#[cfg(target_arch = "x86_64")]
fn xinuse() -> Option<u64> {
    use std::arch::x86_64::__cpuid_count;
    let (osxsave, xgetbv1) = (
        __cpuid_count(1, 0).ecx & (1 << 27) != 0,
        __cpuid_count(0xD, 1).eax & (1 << 2) != 0,
    );
    if !(osxsave && xgetbv1) {
        return None;
    }
    let (lo, hi): (u32, u32);
    // SAFETY: xgetbv with ecx = 1 is supported (checked above) and only reads a register.
    unsafe {
        std::arch::asm!("xgetbv", in("ecx") 1u32, out("eax") lo, out("edx") hi, options(nomem, nostack, preserves_flags))
    };
    Some(u64::from(hi) << 32 | u64::from(lo))
}

/// Dirty upper vector state left behind by a kernel makes the SSE code that runs next on the
/// same thread (softmax, libm's expf) ~30× slower: faer's kernels once did that (see
/// `gemm.rs`). Rust `target_feature` functions end with `vzeroupper`; this reads the CPU's own
/// record on every worker after each GEMM path, so it checks the state itself, not a timing.
#[cfg(target_arch = "x86_64")]
#[test]
fn gemms_leave_no_dirty_upper_vector_state() {
    const UPPER: u64 = (1 << 2) | (1 << 6);
    let Some(_) = xinuse() else {
        eprintln!("this CPU does not report XINUSE: nothing to check");
        return;
    };
    if !std::arch::is_x86_feature_detected!("avx") {
        return;
    }
    // The probe works: dirtying the upper half of ymm1 shows (the asm declares only xmm1, so the
    // compiler adds no vzeroupper of its own), and vzeroupper clears it.
    // SAFETY: AVX is available (checked above); these only change register state.
    let dirty = unsafe {
        std::arch::asm!("vpcmpeqd ymm1, ymm1, ymm1", out("xmm1") _);
        let dirty = xinuse().unwrap_or(0) & UPPER;
        std::arch::asm!("vzeroupper");
        dirty
    };
    if dirty == 0 {
        eprintln!("this CPU keeps no record of dirty upper state (no penalty to guard against)");
        return;
    }
    assert_eq!(
        xinuse().unwrap_or(0) & UPPER,
        0,
        "vzeroupper did not clear the upper state"
    );

    let (m, k, n) = (100, 512, 960);
    let (x, w) = inputs(m, k, n, 1);
    let packed = PackedWeight::from_f32(&w, n, k).expect("pack");
    let dev = crate::Device::Cpu;
    let xt = crate::Tensor::from_f32(x.clone(), [m, k], &dev).expect("x");
    let wt = crate::Tensor::from_f32(w, [n, k], &dev).expect("w");
    pool(2).install(|| {
        for kernel in [Kernel::Avx512, Kernel::Avx2, Kernel::Scalar]
            .into_iter()
            .filter(|k| k.is_available())
        {
            run(kernel, &x, m, &packed);
            let states = rayon::broadcast(|_| xinuse().unwrap_or(0) & UPPER);
            assert!(
                states.iter().all(|&s| s == 0),
                "{kernel:?} GEMM left dirty upper state {states:x?} on the workers"
            );
        }
        // faer (row-major weight, not packed) through the public linear layer.
        xt.linear(&wt, None).expect("faer linear");
        let states = rayon::broadcast(|_| xinuse().unwrap_or(0) & UPPER);
        assert!(
            states.iter().all(|&s| s == 0),
            "the faer GEMM left dirty upper state {states:x?} on the workers"
        );
    });
}
