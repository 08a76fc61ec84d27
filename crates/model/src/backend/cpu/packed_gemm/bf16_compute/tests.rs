//! Every bf16 kernel against the f64 reference on the bf16-rounded operands (which it must match
//! to f32 accumulation error), on odd shapes; thread counts against each other; the packing.

use super::*;
use crate::backend::reference;
use crate::rng::SeededRng;

fn inputs(m: usize, k: usize, n: usize, seed: u64) -> (Vec<f32>, Vec<bf16>) {
    let mut rng = SeededRng::new(seed);
    let x = rng.normal_f32(m * k);
    let scale = 1.0 / (k.max(1) as f32).sqrt();
    let w = rng
        .normal_f32(n * k)
        .into_iter()
        .map(|v| bf16::from_f32(v * scale))
        .collect();
    (x, w)
}

fn kernels() -> Vec<Bf16Kernel> {
    let ks: Vec<Bf16Kernel> = Bf16Kernel::ALL
        .into_iter()
        .filter(|k| k.is_available())
        .collect();
    eprintln!("bf16 kernels on this CPU: {ks:?}");
    ks
}

fn run(kernel: Bf16Kernel, x: &[f32], m: usize, w: &PairPanels, n: usize, k: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; m * n];
    gemm(kernel, x, m, w, n, k, &mut out, false).expect("gemm");
    out
}

/// The f64 product of the bf16-rounded x and W: what the kernels compute up to f32 sums.
fn reference_on_rounded(x: &[f32], w: &[bf16], m: usize, k: usize, n: usize) -> Vec<f32> {
    let xr: Vec<f32> = x.iter().map(|&v| bf16::from_f32(v).to_f32()).collect();
    let wr: Vec<f32> = w.iter().map(|v| v.to_f32()).collect();
    reference::matmul(&xr, &wr, m, k, n, true)
}

#[track_caller]
fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / w.abs().max(1.0);
        assert!(
            err <= tol,
            "{what}: element {i} is {g}, reference {w} (relative error {err:.2e})"
        );
    }
}

/// M off every kernel height (16, 8, 4), K off 32 and across the K block, N across panels.
const SHAPES: &[(usize, usize, usize)] = &[
    (1, 1, 1),
    (1, 64, 48),
    (3, 7, 5),
    (17, 255, 47),
    (15, 33, 49),
    (63, 511, 97),
    (65, 513, 96),
    (100, 600, 145),
    (7, 1030, 1),
    (33, 2050, 50),
];

#[test]
fn every_kernel_matches_the_f64_reference_on_odd_shapes() {
    for kernel in kernels() {
        for &(m, k, n) in SHAPES {
            let (x, w) = inputs(m, k, n, (m * 131 + k * 7 + n) as u64);
            let panels = PairPanels::pack(&w, n, k);
            let got = run(kernel, &x, m, &panels, n, k);
            // Exact bf16 products summed in f32: f32-sized error only.
            assert_close(
                &format!("{kernel:?} {m}x{k}x{n}"),
                &got,
                &reference_on_rounded(&x, &w, m, k, n),
                1e-4,
            );
            // Against the unrounded x: the bf16 rounding of x (2^-9 relative) shows.
            let wide: Vec<f32> = w.iter().map(|v| v.to_f32()).collect();
            assert_close(
                &format!("{kernel:?} {m}x{k}x{n} vs f32 x"),
                &got,
                &reference::matmul(&x, &wide, m, k, n, true),
                2e-2,
            );
        }
    }
}

#[test]
fn accumulate_adds_onto_the_output() {
    for kernel in kernels() {
        for &(m, k, n) in &[(5, 300, 50), (20, 64, 96), (33, 0, 7), (16, 1100, 48)] {
            let (x, w) = inputs(m, k, n, 3);
            let start = SeededRng::new(4).normal_f32(m * n);
            let mut out = start.clone();
            gemm(
                kernel,
                &x,
                m,
                &PairPanels::pack(&w, n, k),
                n,
                k,
                &mut out,
                true,
            )
            .expect("gemm");
            let want: Vec<f32> = reference_on_rounded(&x, &w, m, k, n)
                .iter()
                .zip(&start)
                .map(|(p, s)| p + s)
                .collect();
            assert_close(
                &format!("{kernel:?} accumulate {m}x{k}x{n}"),
                &out,
                &want,
                1e-4,
            );
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    for kernel in kernels() {
        for &(m, k, n) in &[
            (612, 300, 1000),
            (100, 1030, 500),
            (17, 2048, 97),
            (3, 600, 5000),
        ] {
            let (x, w) = inputs(m, k, n, 11);
            let panels = PairPanels::pack(&w, n, k);
            let results: Vec<Vec<f32>> = [1, 2, 3]
                .iter()
                .map(|&t| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(t)
                        .build()
                        .expect("pool")
                        .install(|| run(kernel, &x, m, &panels, n, k))
                })
                .collect();
            for (t, r) in results.iter().enumerate().skip(1) {
                assert!(
                    r.iter()
                        .zip(&results[0])
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{kernel:?} {m}x{k}x{n}: {} threads differ from 1",
                    t + 1
                );
            }
        }
    }
}

#[test]
fn avx512_bf16_and_portable_give_the_same_bits() {
    // Both add each pair's odd product, then its even one, rounding in f32 (vdpbf16ps's
    // documented order); AMX's internal order is not documented, so it is held to the tolerance.
    if !Bf16Kernel::Avx512Bf16.is_available() {
        return;
    }
    for &(m, k, n) in SHAPES {
        let (x, w) = inputs(m, k, n, 21);
        let panels = PairPanels::pack(&w, n, k);
        let a = run(Bf16Kernel::Avx512Bf16, &x, m, &panels, n, k);
        let b = run(Bf16Kernel::Portable, &x, m, &panels, n, k);
        assert!(
            a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{m}x{k}x{n}"
        );
    }
}

#[test]
fn packing_round_trips() {
    let (n, k) = (97, 33);
    let (_, w) = inputs(1, k, n, 9);
    let panels = PairPanels::pack(&w, n, k);
    assert_eq!(panels.kp(), 64);
    assert_eq!(panels.unpack(n, k), w);
    assert_eq!(panels.size_in_bytes(), 3 * NR * 64 * 2);
}

#[test]
fn a_kernel_this_cpu_lacks_is_an_error() {
    for kernel in Bf16Kernel::ALL.into_iter().filter(|k| !k.is_available()) {
        let panels = PairPanels::pack(&[bf16::ONE; 4], 2, 2);
        let err = gemm(kernel, &[1.0; 2], 1, &panels, 2, 2, &mut [0.0; 2], false);
        assert!(err.is_err(), "{kernel:?}");
    }
    assert!(Bf16Kernel::Portable.is_available());
    let report = Bf16Kernel::report();
    assert_eq!(report.len(), 3);
    assert!(report.iter().all(|r| !r.why.is_empty()));
}
