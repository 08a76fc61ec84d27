//! Which GEMM kernels this CPU gets, and why: the f32 family (AVX-512, AVX2, scalar) of the f32
//! and bf16-stored modes, and the bf16 family (AMX-BF16, AVX-512-BF16, portable) of the fast
//! mode. Each is detected at run time (CPUID, XCR0, the Linux AMX permission) and can be forced
//! with `INTERNVLA_F32_KERNEL` / `INTERNVLA_BF16_KERNEL`. Also the measured peak rate of each
//! family, for benchmarks that report a fraction of it.

use crate::backend::cpu::packed_gemm::bf16_compute::{Bf16Kernel, KERNEL_ENV};
use crate::backend::cpu::packed_gemm::{Kernel, F32_KERNEL_ENV};
use crate::backend::cpu::peak::{self, PeakKind};
use crate::Result;

/// One kernel: whether this CPU runs it, whether products use it, and why.
#[derive(Clone, Debug)]
pub struct KernelInfo {
    /// "f32" or "bf16": the precision family (f32: modes f32 and bf16; bf16: bf16-fast).
    pub family: &'static str,
    /// The kernel's name, as its environment variable takes it.
    pub name: &'static str,
    /// Whether this CPU and OS run it.
    pub available: bool,
    /// Whether products of its family use it (detection or the environment override).
    pub selected: bool,
    /// Why it is (not) available.
    pub why: String,
}

/// Every kernel of both families, fastest first within each.
pub fn report() -> Vec<KernelInfo> {
    let f32_selected = Kernel::selected().ok();
    let bf16_selected = Bf16Kernel::selected().ok();
    let mut out: Vec<KernelInfo> = Kernel::ALL
        .into_iter()
        .map(|k| KernelInfo {
            family: "f32",
            name: k.name(),
            available: k.is_available(),
            selected: f32_selected == Some(k),
            why: f32_why(k),
        })
        .collect();
    out.extend(
        Bf16Kernel::report()
            .into_iter()
            .zip(Bf16Kernel::ALL)
            .map(|(r, k)| KernelInfo {
                family: "bf16",
                name: r.name,
                available: r.available,
                selected: bf16_selected == Some(k),
                why: r.why,
            }),
    );
    out
}

fn f32_why(k: Kernel) -> String {
    match k {
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => format!(
            "CPUID: avx512f {}",
            std::arch::is_x86_feature_detected!("avx512f")
        ),
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => format!(
            "CPUID: avx2 {}, fma {}",
            std::arch::is_x86_feature_detected!("avx2"),
            std::arch::is_x86_feature_detected!("fma")
        ),
        Kernel::Scalar => "plain Rust, runs everywhere".into(),
        #[allow(unreachable_patterns)]
        _ => "not an x86-64 CPU".into(),
    }
}

/// The environment overrides: (variable, what it is set to), for both families.
pub fn overrides() -> Vec<(&'static str, Option<String>)> {
    [F32_KERNEL_ENV, KERNEL_ENV]
        .into_iter()
        .map(|v| (v, std::env::var(v).ok()))
        .collect()
}

/// The names of the kernels products use now: (f32 family, bf16 family); an error when an
/// override names a kernel this CPU lacks.
pub fn selected() -> Result<(&'static str, &'static str)> {
    Ok((Kernel::selected()?.name(), Bf16Kernel::selected()?.name()))
}

/// A peak instruction stream of [`peak_gflops`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Peak {
    /// AVX-512F f32 FMA (the f32 modes' ceiling).
    F32Avx512,
    /// AVX2 + FMA f32 (the f32 ceiling where AVX-512 is absent).
    F32Avx2,
    /// AMX `tdpbf16ps` (the fast mode's ceiling with AMX).
    Bf16Amx,
    /// AVX-512-BF16 `vdpbf16ps`.
    Bf16Avx512,
}

/// The measured peak rate (GFLOP/s) of `kind` over `threads` threads at once, from register-only
/// loops run for about `ms` milliseconds (best block per thread); None where the CPU lacks it.
pub fn peak_gflops(kind: Peak, threads: usize, ms: u64) -> Option<f64> {
    let kind = match kind {
        Peak::F32Avx512 => PeakKind::F32Avx512,
        Peak::F32Avx2 => PeakKind::F32Avx2,
        Peak::Bf16Amx => PeakKind::Bf16Amx,
        Peak::Bf16Avx512 => PeakKind::Bf16Avx512,
    };
    peak::gflops(kind, threads, ms)
}
