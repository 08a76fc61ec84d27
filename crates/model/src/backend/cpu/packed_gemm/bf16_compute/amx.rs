//! The AMX-BF16 micro-kernel: 16 rows × one 48-wide panel, three 16×16 f32 accumulator tiles.
//!
//! Tiles (one configuration for every call, loaded once per task with `ldtilecfg`):
//! tmm0-2 the C tiles (16 rows × 64 bytes), tmm3 the x tile (16 rows × 32 bf16), tmm4-6 the
//! weight tiles (16 k-pairs × 16 columns × 2 bf16, the VNNI layout the panels are stored in).
//! Per 32 k: one x load, three weight loads, three `tdpbf16ps` (16·16·32 multiply-adds each).
//!
//! The instructions go through stable inline assembly (Rust has no stable AMX intrinsics); each
//! micro-kernel call is one `asm!` block, so no tile register lives across compiler-generated code.

use super::NR;
use std::arch::asm;
use std::sync::OnceLock;

/// Rows per micro-kernel call: one full tile.
pub(super) const MR: usize = 16;

/// The 64-byte tile configuration `ldtilecfg` reads (palette 1).
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

const fn config() -> TileConfig {
    let mut c = [0u8; 64];
    c[0] = 1; // palette 1: 8 tiles of up to 16 rows × 64 bytes
    let mut t = 0;
    while t < 7 {
        c[16 + 2 * t] = 64; // bytes per row
        c[48 + t] = 16; // rows
        t += 1;
    }
    TileConfig(c)
}

static CONFIG: TileConfig = config();

/// Linux keeps AMX tile data off until the process asks for it (`arch_prctl(ARCH_REQ_XCOMP_PERM,
/// XFEATURE_XTILEDATA)`); the permission is process-wide. Asked once; false when refused (an old
/// kernel, or a seccomp filter), and the kernel then falls back to AVX-512-BF16.
pub(super) fn permission_granted() -> bool {
    static GRANTED: OnceLock<bool> = OnceLock::new();
    *GRANTED.get_or_init(|| {
        const SYS_ARCH_PRCTL: i64 = 158;
        const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
        const XFEATURE_XTILEDATA: i64 = 18;
        let ret: i64;
        // SAFETY: arch_prctl with ARCH_REQ_XCOMP_PERM only changes this process's permitted
        // xstate features; `syscall` clobbers rcx and r11, declared here.
        unsafe {
            asm!(
                "syscall",
                inlateout("rax") SYS_ARCH_PRCTL => ret,
                in("rdi") ARCH_REQ_XCOMP_PERM,
                in("rsi") XFEATURE_XTILEDATA,
                lateout("rcx") _,
                lateout("r11") _,
                options(nostack)
            )
        };
        ret == 0
    })
}

/// Loads the tile configuration on this thread (tile state is per thread).
///
/// # Safety
/// AMX-TILE is available and [`permission_granted`] returned true.
pub(super) unsafe fn configure() {
    // SAFETY: the caller's; CONFIG is a valid palette-1 configuration.
    unsafe { asm!("ldtilecfg [{0}]", in(reg) CONFIG.0.as_ptr(), options(nostack, readonly)) };
}

/// Returns the tile registers to their initial state, so context switches stop saving 8 KiB.
///
/// # Safety
/// AMX-TILE is available.
pub(super) unsafe fn release() {
    // SAFETY: the caller's.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// c[16, NR] = (load_c ? c : 0) + a · b over `kc` (a multiple of 32, ≥ 32) values of k: a is 16
/// rows of bf16 x, `lda` elements apart; b the [kc/2][NR][2] block of a pair-interleaved panel.
///
/// # Safety
/// [`configure`] ran on this thread; `a` addresses 16 rows of `kc` readable bf16 `lda` apart,
/// `b` `kc·NR` bf16, and `c` 16 rows of `NR` writable f32 `ldc` apart, all owned by the caller.
pub(super) unsafe fn tile(
    kc: usize,
    a: *const u16,
    lda: usize,
    b: *const u16,
    c: *mut f32,
    ldc: usize,
    load_c: bool,
) {
    debug_assert!(kc >= 32 && kc.is_multiple_of(32));
    // SAFETY: the caller's; every load/store stays inside the rows and columns above (a: 64
    // bytes per row per step, b: 16 pair rows of 192 bytes per step, c: 16 rows × 192 bytes).
    unsafe {
        asm!(
            "test {load:e}, {load:e}",
            "jz 2f",
            "tileloadd tmm0, [{c} + {ldc}*1]",
            "tileloadd tmm1, [{c} + {ldc}*1 + 64]",
            "tileloadd tmm2, [{c} + {ldc}*1 + 128]",
            "jmp 3f",
            "2:",
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "3:",
            "tileloadd tmm3, [{a} + {lda}*1]",
            "tileloadd tmm4, [{b} + {ldb}*1]",
            "tileloadd tmm5, [{b} + {ldb}*1 + 64]",
            "tileloadd tmm6, [{b} + {ldb}*1 + 128]",
            "tdpbf16ps tmm0, tmm3, tmm4",
            "tdpbf16ps tmm1, tmm3, tmm5",
            "tdpbf16ps tmm2, tmm3, tmm6",
            "add {a}, 64",
            "add {b}, {bstep}",
            "dec {steps}",
            "jnz 3b",
            "tilestored [{c} + {ldc}*1], tmm0",
            "tilestored [{c} + {ldc}*1 + 64], tmm1",
            "tilestored [{c} + {ldc}*1 + 128], tmm2",
            load = in(reg) u32::from(load_c),
            c = in(reg) c,
            ldc = in(reg) ldc * 4,
            a = inout(reg) a => _,
            lda = in(reg) lda * 2,
            b = inout(reg) b => _,
            ldb = in(reg) NR * 4,
            bstep = in(reg) 16 * NR * 4,
            steps = inout(reg) kc / 32 => _,
            options(nostack)
        )
    };
}

/// `iters` rounds of three independent `tdpbf16ps` on tiles already in registers (the peak
/// loop of [`crate::cpu_kernels::peak_gflops`]); configures and releases the tiles itself.
///
/// # Safety
/// AMX-BF16 is available and [`permission_granted`] returned true.
pub(crate) unsafe fn peak_loop(iters: u64) {
    // SAFETY: the caller's; tiles are configured first and only registers are used.
    unsafe {
        configure();
        asm!(
            "tilezero tmm0", "tilezero tmm1", "tilezero tmm2",
            "tilezero tmm3", "tilezero tmm4", "tilezero tmm5", "tilezero tmm6",
            "2:",
            "tdpbf16ps tmm0, tmm3, tmm4",
            "tdpbf16ps tmm1, tmm3, tmm5",
            "tdpbf16ps tmm2, tmm3, tmm6",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) iters.max(1) => _,
            options(nostack, nomem)
        );
        release();
    }
}
