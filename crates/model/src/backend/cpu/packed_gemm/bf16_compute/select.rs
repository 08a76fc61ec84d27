//! Which bf16 kernel runs: detected once from CPUID, XCR0 and the Linux AMX permission, or forced
//! with `INTERNVLA_BF16_KERNEL=amx|avx512-bf16|portable` (tests and benchmarks cover every kernel
//! this CPU has; forcing one it lacks is an error at the first product, not a crash).

#[cfg(target_arch = "x86_64")]
use super::{amx, avx512bf16};
use super::{portable, MR_MAX};
use crate::{Error, Result};
use std::sync::OnceLock;

/// The environment variable that forces a bf16 kernel.
pub(crate) const KERNEL_ENV: &str = "INTERNVLA_BF16_KERNEL";

/// Which micro-kernel computes the bf16 tiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Bf16Kernel {
    /// AMX-BF16 tiles: 16 rows × 48 columns per call, `tdpbf16ps`.
    Amx,
    /// AVX-512-BF16: 8 rows × 48 columns, `vdpbf16ps`.
    Avx512Bf16,
    /// Portable Rust: 4 rows × 48 columns.
    Portable,
}

const _: () = assert!(portable::MR <= MR_MAX);
#[cfg(target_arch = "x86_64")]
const _: () = assert!(amx::MR == MR_MAX && avx512bf16::MR <= MR_MAX);

/// One line of the CPU report: a kernel, whether this CPU runs it, and why (not).
#[derive(Clone, Debug)]
pub(crate) struct KernelReport {
    pub name: &'static str,
    pub available: bool,
    pub why: String,
}

impl Bf16Kernel {
    /// Every kernel, fastest first.
    pub(crate) const ALL: [Bf16Kernel; 3] = [
        Bf16Kernel::Amx,
        Bf16Kernel::Avx512Bf16,
        Bf16Kernel::Portable,
    ];

    /// The name `INTERNVLA_BF16_KERNEL` takes.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Bf16Kernel::Amx => "amx",
            Bf16Kernel::Avx512Bf16 => "avx512-bf16",
            Bf16Kernel::Portable => "portable",
        }
    }

    pub(super) fn is_amx(self) -> bool {
        self == Bf16Kernel::Amx
    }

    /// Rows per micro-kernel call.
    pub(super) fn mr(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Amx => amx::MR,
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Avx512Bf16 => avx512bf16::MR,
            _ => portable::MR,
        }
    }

    /// Whether this CPU (and OS) runs the kernel, and why (not).
    pub(crate) fn check(self) -> (bool, String) {
        match self {
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Amx => amx_support(),
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Avx512Bf16 => {
                let f = std::arch::is_x86_feature_detected!("avx512f");
                let b = std::arch::is_x86_feature_detected!("avx512bf16");
                match (f, b) {
                    (true, true) => (true, "CPUID: avx512f and avx512_bf16".into()),
                    _ => (false, format!("CPUID: avx512f {f}, avx512_bf16 {b}")),
                }
            }
            Bf16Kernel::Portable => (true, "plain Rust, runs everywhere".into()),
            #[allow(unreachable_patterns)]
            _ => (false, "not an x86-64 CPU".into()),
        }
    }

    /// Whether this CPU runs the kernel.
    pub(crate) fn is_available(self) -> bool {
        static CACHE: OnceLock<[bool; 3]> = OnceLock::new();
        let cache = CACHE.get_or_init(|| Bf16Kernel::ALL.map(|k| k.check().0));
        cache[self as usize]
    }

    /// The fastest kernel this CPU runs.
    pub(crate) fn detect() -> Bf16Kernel {
        Bf16Kernel::ALL
            .into_iter()
            .find(|k| k.is_available())
            .unwrap_or(Bf16Kernel::Portable)
    }

    /// The kernel the fast mode uses: `INTERNVLA_BF16_KERNEL` when set, else [`Self::detect`].
    pub(crate) fn selected() -> Result<Bf16Kernel> {
        static CHOICE: OnceLock<std::result::Result<Bf16Kernel, String>> = OnceLock::new();
        CHOICE
            .get_or_init(|| match std::env::var(KERNEL_ENV) {
                Err(_) => Ok(Bf16Kernel::detect()),
                Ok(name) => match Bf16Kernel::ALL
                    .into_iter()
                    .find(|k| k.name() == name.trim())
                {
                    None => Err(format!(
                        "{KERNEL_ENV}={name:?}: expected one of amx, avx512-bf16, portable"
                    )),
                    Some(k) => match k.check() {
                        (true, _) => Ok(k),
                        (false, why) => Err(format!("{KERNEL_ENV}={name}: unavailable ({why})")),
                    },
                },
            })
            .clone()
            .map_err(Error::Msg)
    }

    /// One report line per kernel, fastest first.
    pub(crate) fn report() -> Vec<KernelReport> {
        Bf16Kernel::ALL
            .into_iter()
            .map(|k| {
                let (available, why) = k.check();
                KernelReport {
                    name: k.name(),
                    available,
                    why,
                }
            })
            .collect()
    }
}

/// AMX needs the CPUID bits (leaf 7: EDX bit 24 AMX-TILE, bit 22 AMX-BF16), the OS enabling the
/// tile state in XCR0 (bits 17 XTILECFG and 18 XTILEDATA), and Linux granting this process the
/// tile data (`arch_prctl(ARCH_REQ_XCOMP_PERM, 18)`).
#[cfg(target_arch = "x86_64")]
fn amx_support() -> (bool, String) {
    use std::arch::x86_64::{__cpuid, __cpuid_count};
    if __cpuid(0).eax < 7 {
        return (false, "CPUID has no leaf 7".into());
    }
    let edx = __cpuid_count(7, 0).edx;
    let (tile, bf16) = (edx & (1 << 24) != 0, edx & (1 << 22) != 0);
    if !(tile && bf16) {
        return (false, format!("CPUID.7: amx_tile {tile}, amx_bf16 {bf16}"));
    }
    if __cpuid(1).ecx & (1 << 27) == 0 {
        return (false, "the OS has not enabled XSAVE (no OSXSAVE)".into());
    }
    let (lo, _hi): (u32, u32);
    // SAFETY: OSXSAVE is set (checked above), so xgetbv with ecx = 0 is supported; it only
    // reads XCR0.
    unsafe {
        std::arch::asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") _hi,
            options(nomem, nostack, preserves_flags))
    };
    let xcr0_tiles = lo & (0b11 << 17) == 0b11 << 17;
    if !xcr0_tiles {
        return (
            false,
            format!("XCR0 {lo:#x}: the OS has not enabled the tile state (bits 17, 18)"),
        );
    }
    if !amx::permission_granted() {
        return (
            false,
            "Linux refused arch_prctl(ARCH_REQ_XCOMP_PERM, XTILEDATA)".into(),
        );
    }
    (
        true,
        "CPUID: amx_tile, amx_bf16; XCR0 tile state on; Linux granted XTILEDATA".into(),
    )
}
