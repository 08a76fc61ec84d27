//! `internvla doctor`: what this machine and this build can run on. The GPU part lists every
//! adapter wgpu finds (name, backend, device type, driver), the features and limits the kernels
//! care about, and runs a small GEMM on each against the CPU backend, with the dispatches and
//! submissions it took; then which device each command uses by default and with `--device wgpu`.

use clap::Parser;

#[derive(Parser)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    println!("internvla {}", env!("CARGO_PKG_VERSION"));
    println!(
        "cpu: {} threads (rayon)",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let gpu = wgpu_report();
    println!();
    println!("devices per command (logits, act, infer, serve, Python Policy.load):");
    println!("  default            --device cpu");
    match gpu {
        Some(name) => println!("  --device wgpu      wgpu:0 = {name}"),
        None => println!("  --device wgpu      unavailable (see above)"),
    }
    Ok(())
}

/// Prints the wgpu section; returns the name of adapter 0 when one works.
#[cfg(feature = "wgpu")]
fn wgpu_report() -> Option<String> {
    use internvla_model::backend::wgpu::{adapters_report, dispatch_stats, no_adapter_hint};
    use internvla_model::{Device, Tensor};
    println!("wgpu: built in (wgpu 30, WGSL kernels)");
    let adapters = adapters_report();
    if adapters.is_empty() {
        println!("  no adapter found: {}", no_adapter_hint());
        return None;
    }
    let mut first_working = None;
    for a in &adapters {
        println!("  wgpu:{} {}", a.ordinal, a.name);
        println!(
            "    backend {}, device type {}, driver {}",
            a.backend, a.device_type, a.driver
        );
        let subgroups = a.subgroups.map_or("no".to_string(), |(lo, hi)| {
            format!("yes (sizes {lo}..{hi})")
        });
        println!(
            "    features: shader-f16 {}, subgroups {subgroups}",
            if a.shader_f16 { "yes" } else { "no" }
        );
        println!(
            "    limits: storage binding {} MiB, buffer {} MiB, workgroup memory {} KiB, \
             {} invocations/workgroup, {} workgroups/dim",
            a.max_storage_buffer_binding_size >> 20,
            a.max_buffer_size >> 20,
            a.max_compute_workgroup_storage_size >> 10,
            a.max_compute_invocations_per_workgroup,
            a.max_compute_workgroups_per_dimension
        );
        // A 64×96×80 linear layer on the adapter against the CPU backend.
        let device = Device::Wgpu(a.ordinal);
        let (m, k, n) = (64, 96, 80);
        let x: Vec<f32> = (0..m * k)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) / 7.0)
            .collect();
        let w: Vec<f32> = (0..n * k)
            .map(|i| ((i * 5 % 11) as f32 - 5.0) / 9.0)
            .collect();
        let smoke = || -> internvla_model::Result<f32> {
            let cpu = Tensor::from_f32(x.clone(), [m, k], &Device::Cpu)?
                .linear(&Tensor::from_f32(w.clone(), [n, k], &Device::Cpu)?, None)?;
            let gpu = Tensor::from_f32(x.clone(), [m, k], &device)?
                .linear(&Tensor::from_f32(w.clone(), [n, k], &device)?, None)?;
            let gpu = Tensor::from_f32(gpu.to_vec_f32()?, [m, n], &Device::Cpu)?;
            gpu.max_abs_diff(&cpu)
        };
        let start = std::time::Instant::now();
        match smoke() {
            Ok(d) => {
                let s = dispatch_stats(a.ordinal);
                println!(
                    "    smoke test: linear {m}x{k}x{n} |Δ| vs cpu {d:.1e} in {:.0} ms (device open \
                     and kernel compile included): {} dispatches, {} submissions, {} readbacks",
                    start.elapsed().as_secs_f64() * 1e3,
                    s.dispatches,
                    s.submissions,
                    s.readbacks
                );
                first_working.get_or_insert_with(|| a.name.clone());
            }
            Err(e) => println!("    smoke test failed: {e}"),
        }
    }
    first_working
}

/// Prints the wgpu section of a build without the backend.
#[cfg(not(feature = "wgpu"))]
fn wgpu_report() -> Option<String> {
    println!("wgpu: not built in (rebuild with `cargo build -p internvla-cli --features wgpu`)");
    None
}
