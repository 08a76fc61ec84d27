//! `internvla doctor`: what this machine and this build give the runtime.
//!
//! - CPU ([`cpu_report`]): which GEMM kernel each precision gets (AMX-BF16 / AVX-512-BF16 /
//!   portable for `--precision bf16-fast`; AVX-512 / AVX2 / scalar for f32 and bf16) and why, the
//!   environment overrides, the threads, and (with `--peak`) the measured peak rate of each
//!   kernel family.
//! - GPU ([`wgpu_report`]): every adapter wgpu finds (name, backend, device type, driver), the
//!   features and limits the kernels care about, and a small GEMM on each against the CPU
//!   backend, with the dispatches and submissions it took.
//! - Then which device each command uses by default and with `--device wgpu`.

use anyhow::Result;
use internvla_model::cpu_kernels::{self, Peak};
use std::fmt::Write as _;

/// Arguments of `doctor`.
#[derive(clap::Args)]
pub struct Args {
    /// Also measure the peak multiply-add rate of each kernel family (about a second).
    #[arg(long)]
    pub peak: bool,
}

/// Prints every section.
pub fn run(args: Args) -> Result<()> {
    println!("internvla {}", env!("CARGO_PKG_VERSION"));
    print!("{}", cpu_report(args.peak)?);
    println!();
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

/// The CPU section: kernels per precision, why, overrides, threads, optional measured peaks.
pub fn cpu_report(peak: bool) -> Result<String> {
    let mut s = String::new();
    writeln!(s, "CPU")?;
    let threads = rayon::current_num_threads();
    writeln!(
        s,
        "  threads: {threads} (rayon; RAYON_NUM_THREADS overrides), {} logical CPUs",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    )?;
    let (f32_kernel, bf16_kernel) = cpu_kernels::selected()?;
    writeln!(
        s,
        "  f32 and bf16 precisions (f32 compute): {f32_kernel} GEMM kernel"
    )?;
    writeln!(
        s,
        "  bf16-fast precision (bf16 products, f32 sums): {bf16_kernel} GEMM kernel"
    )?;
    for family in ["f32", "bf16"] {
        writeln!(s, "  {family} kernels, fastest first:")?;
        for k in cpu_kernels::report()
            .into_iter()
            .filter(|k| k.family == family)
        {
            let mark = match (k.selected, k.available) {
                (true, _) => "in use",
                (false, true) => "available",
                (false, false) => "unavailable",
            };
            writeln!(s, "    {:<12} {:<11} {}", k.name, mark, k.why)?;
        }
    }
    for (var, value) in cpu_kernels::overrides() {
        match value {
            Some(v) => writeln!(s, "  {var}={v} (forced)")?,
            None => writeln!(s, "  {var} unset (detected)")?,
        }
    }
    if peak {
        writeln!(
            s,
            "  measured peak, register-only loops (GFLOP/s, 1 thread / {threads}):"
        )?;
        for (name, kind) in [
            ("AVX-512 f32 FMA", Peak::F32Avx512),
            ("AVX2 f32 FMA", Peak::F32Avx2),
            ("AVX-512-BF16 vdpbf16ps", Peak::Bf16Avx512),
            ("AMX-BF16 tdpbf16ps", Peak::Bf16Amx),
        ] {
            let one = cpu_kernels::peak_gflops(kind, 1, 300);
            let all = cpu_kernels::peak_gflops(kind, threads, 300);
            match (one, all) {
                (Some(a), Some(b)) => writeln!(s, "    {name:<24} {a:>8.0} / {b:>8.0}")?,
                _ => writeln!(s, "    {name:<24} not on this CPU")?,
            }
        }
    }
    Ok(s)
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
