//! `internvla doctor`: what this machine gives the runtime. The CPU section ([`cpu_report`]):
//! which GEMM kernel each precision gets (AMX-BF16 / AVX-512-BF16 / portable for
//! `--precision bf16-fast`; AVX-512 / AVX2 / scalar for f32 and bf16) and why, the environment
//! overrides, the threads, and (with `--peak`) the measured peak rate of each kernel family.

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
    print!("{}", cpu_report(args.peak)?);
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
