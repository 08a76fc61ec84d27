//! GEMM probe at the model's linear shapes: faer (a row-major weight) against the packed kernel
//! (`Tensor::pack_for_cpu_linear`), on 1 and 2 rayon threads, best of N runs.
//!
//! `cargo run --release -p internvla-model --example gemm_probe [-- --runs 7 --shape 100,2048,6144 --bf16]`

use internvla_model::{DType, Device, Tensor};
use std::time::Instant;

fn random(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
        })
        .collect()
}

fn best_of(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let runs: usize = arg("--runs").and_then(|v| v.parse().ok()).unwrap_or(7);
    let bf16 = args.iter().any(|a| a == "--bf16");
    let shapes: Vec<(usize, usize, usize)> = match arg("--shape") {
        Some(s) => {
            let v: Vec<usize> = s.split(',').filter_map(|x| x.parse().ok()).collect();
            vec![(v[0], v[1], v[2])]
        }
        None => vec![
            (100, 2048, 6144),
            (612, 2048, 6144),
            (100, 1024, 3072),
            (512, 1024, 4096),
            (50, 1024, 3072),
            (100, 6144, 2048),
            (100, 1024, 8192),
        ],
    };
    let pools: Vec<(usize, rayon::ThreadPool)> = [1usize, 2]
        .iter()
        .map(|&t| {
            (
                t,
                rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .expect("pool"),
            )
        })
        .collect();
    println!(
        "{:<18} {:>12} {:>12} {:>12} {:>12}   (GFLOP/s, best of {runs}{})",
        "M x K x N",
        "faer 1t",
        "packed 1t",
        "faer 2t",
        "packed 2t",
        if bf16 { ", bf16 weights" } else { "" }
    );
    for (m, k, n) in shapes {
        let x = Tensor::from_f32(random(m * k, 1, 1.0), [m, k], &Device::Cpu).expect("x");
        let mut w = Tensor::from_f32(random(n * k, 2, 0.02), [n, k], &Device::Cpu).expect("w");
        if bf16 {
            w = w.to_dtype(DType::BF16).expect("bf16");
        }
        let packed = w.pack_for_cpu_linear().expect("pack");
        let gf = |t: f64| 2.0 * (m * k * n) as f64 / t / 1e9;
        let mut row = Vec::new();
        for (_, pool) in &pools {
            for weight in [&w, &packed] {
                row.push(gf(pool.install(|| {
                    best_of(runs, || {
                        drop(std::hint::black_box(
                            x.linear(weight, None).expect("linear"),
                        ))
                    })
                })));
            }
        }
        println!(
            "{:<18} {:>12.1} {:>12.1} {:>12.1} {:>12.1}",
            format!("{m}x{k}x{n}"),
            row[0],
            row[1],
            row[2],
            row[3]
        );
    }
}
