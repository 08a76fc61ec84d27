//! The bf16-compute GEMM of the fast mode: out[M, N] (+)= bf16(x)[M, K] · Wᵀ with W stored bf16
//! and every product accumulated in f32.
//!
//! **Layout.** The same 48-wide panels as the f32 GEMM, with k in pairs: panel p holds, for each
//! pair q, the 48 pairs (W[48p + j, 2q], W[48p + j, 2q + 1]) side by side ([Kp/2][48][2], K
//! zero-padded to Kp, a multiple of 32). That is the VNNI layout both `tdpbf16ps` (a weight tile
//! is 16 pair rows × 16 columns, 192 bytes apart) and `vdpbf16ps` (one zmm is 16 columns × one
//! pair) read directly, so one packing serves every kernel.
//!
//! **x** is rounded to bf16 (round to nearest even) once per call into a row-major [M16, Kp]
//! scratch, rows padded to a multiple of 16 and K to Kp with zeros: a 16-row AMX tile load never
//! leaves it.
//!
//! **Blocking** as in the f32 GEMM: tasks of (rows, panels); K blocks of [`KC`] outer, so a
//! [KC, 48] weight block (48 KiB) stays in L1 across the row blocks; each output element sums its
//! K blocks in ascending order into `out`, whatever the task split: results are bit-identical for
//! any thread count on a given kernel.

#[cfg(target_arch = "x86_64")]
mod amx;
#[cfg(target_arch = "x86_64")]
mod avx512bf16;
mod portable;
mod select;

pub(crate) use select::{Bf16Kernel, KERNEL_ENV};

/// The AMX peak loop (see `backend::cpu::peak`).
///
/// # Safety
/// AMX is available and permitted ([`Bf16Kernel::is_available`] for [`Bf16Kernel::Amx`]).
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn amx_peak_loop(iters: u64) {
    // SAFETY: the caller's.
    unsafe { amx::peak_loop(iters) }
}

use super::{plan, through_edge_tile, OutPtr, Prefetch, Task, NR, PARALLEL_MIN_MACS};
use crate::{Error, Result};
use half::bf16;
use rayon::prelude::*;
use std::cell::RefCell;

/// K is padded to a multiple of this: one AMX tile row (32 bf16, 64 bytes).
pub(crate) const K_ALIGN: usize = 32;
/// K block: a [KC, NR] bf16 weight block is 48 KiB.
const KC: usize = 512;
/// The most rows any bf16 kernel takes per call (an AMX tile).
const MR_MAX: usize = 16;

/// One 64-byte cache line of bf16 bit patterns.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u16; 32]);

/// A weight W [n, k] in the pair-interleaved panel layout (bf16 bit patterns, 64-byte aligned).
#[derive(Clone)]
pub(crate) struct PairPanels {
    lines: Vec<Line>,
    /// K padded to a multiple of [`K_ALIGN`].
    kp: usize,
}

impl PairPanels {
    fn as_slice(&self) -> &[u16] {
        // SAFETY: `Line` is repr(C) over [u16; 32] with no padding (size 64), so the lines are
        // contiguous initialised u16.
        unsafe {
            std::slice::from_raw_parts(self.lines.as_ptr().cast::<u16>(), self.lines.len() * 32)
        }
    }
    fn as_mut_slice(&mut self) -> &mut [u16] {
        // SAFETY: as in `as_slice`, borrowed mutably through `self`.
        unsafe {
            std::slice::from_raw_parts_mut(
                self.lines.as_mut_ptr().cast::<u16>(),
                self.lines.len() * 32,
            )
        }
    }

    /// Packs row-major W [n, k] (bf16 bit patterns).
    pub(crate) fn pack(w: &[bf16], n: usize, k: usize) -> PairPanels {
        let kp = k.next_multiple_of(K_ALIGN);
        let len = n.div_ceil(NR) * NR * kp;
        let mut panels = PairPanels {
            lines: vec![Line([0; 32]); len / 32],
            kp,
        };
        if k > 0 {
            panels
                .as_mut_slice()
                .par_chunks_mut(kp * NR)
                .enumerate()
                .for_each(|(p, panel)| {
                    for j in 0..NR.min(n - p * NR) {
                        for (kk, v) in w[(p * NR + j) * k..][..k].iter().enumerate() {
                            panel[(kk / 2) * 2 * NR + 2 * j + kk % 2] = v.to_bits();
                        }
                    }
                });
        }
        panels
    }

    /// Padded K.
    #[cfg(test)]
    pub(crate) fn kp(&self) -> usize {
        self.kp
    }

    /// W[row, kk] as bf16.
    pub(crate) fn get(&self, row: usize, kk: usize) -> bf16 {
        let idx = (row / NR) * self.kp * NR + (kk / 2) * 2 * NR + 2 * (row % NR) + kk % 2;
        bf16::from_bits(self.as_slice()[idx])
    }

    /// The row-major [n, k] weight.
    pub(crate) fn unpack(&self, n: usize, k: usize) -> Vec<bf16> {
        let mut w = vec![bf16::ZERO; n * k];
        if k > 0 {
            w.par_chunks_mut(k).enumerate().for_each(|(row, out)| {
                for (kk, v) in out.iter_mut().enumerate() {
                    *v = self.get(row, kk);
                }
            });
        }
        w
    }

    /// Bytes held (padding included).
    #[cfg(test)]
    pub(crate) fn size_in_bytes(&self) -> usize {
        self.lines.len() * 64
    }
}

thread_local! {
    /// The bf16 x of the last call on this thread (see the f32 GEMM's scratch).
    static LHS: RefCell<Vec<u16>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` on a scratch buffer of `len` u16 (contents unspecified).
fn with_lhs_buffer<R>(len: usize, f: impl FnOnce(&mut [u16]) -> R) -> R {
    LHS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            if buf.len() < len {
                buf.resize(len, 0);
            }
            f(&mut buf[..len])
        }
        Err(_) => f(&mut vec![0; len]),
    })
}

/// Rounds x [m, k] to bf16 into `dst` [m16, kp] (row-major; pad rows and columns zero).
fn pack_lhs(x: &[f32], m: usize, k: usize, kp: usize, dst: &mut [u16], parallel: bool) {
    let row = |(r, out): (usize, &mut [u16])| {
        if r < m {
            // At the dispatched width: the conversion is a few integer ops per value.
            crate::backend::cpu::dispatch(
                #[inline(always)]
                || {
                    for (o, &v) in out[..k].iter_mut().zip(&x[r * k..][..k]) {
                        *o = bf16::from_f32(v).to_bits();
                    }
                },
            );
            out[k..].fill(0);
        } else {
            out.fill(0);
        }
    };
    if parallel {
        dst.par_chunks_mut(kp).enumerate().for_each(row);
    } else {
        dst.chunks_mut(kp).enumerate().for_each(row);
    }
}

/// The inputs every task shares.
struct Product<'a> {
    kernel: Bf16Kernel,
    lhs: &'a [u16],
    w: &'a PairPanels,
    n: usize,
    out: OutPtr,
    accumulate: bool,
}

impl Bf16Kernel {
    /// c[rows, NR] (+)= a · b; see the kernels.
    ///
    /// # Safety
    /// The kernel is available (and, for AMX, configured on this thread); `a` holds
    /// `MR_MAX` rows of `lda` from its start when the kernel is AMX, else `rows`; `c` addresses
    /// `rows` rows of `NR` writable floats `ldc` apart (16 for AMX) that nothing else touches.
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        self,
        rows: usize,
        kc: usize,
        a: &[u16],
        lda: usize,
        b: &[u16],
        c: *mut f32,
        ldc: usize,
        load_c: bool,
        prefetch: Prefetch,
    ) {
        debug_assert!(b.len() == kc * NR && a.len() >= (rows - 1) * lda + kc);
        match self {
            // SAFETY (both arms): the caller's; a and b were checked against what is read.
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Amx => unsafe {
                amx::tile(kc, a.as_ptr(), lda, b.as_ptr(), c, ldc, load_c)
            },
            #[cfg(target_arch = "x86_64")]
            Bf16Kernel::Avx512Bf16 => unsafe {
                avx512bf16::tile(
                    rows,
                    kc,
                    a.as_ptr(),
                    lda,
                    b.as_ptr(),
                    c,
                    ldc,
                    load_c,
                    prefetch,
                )
            },
            // SAFETY: `c` is the caller's.
            _ => unsafe { portable::tile(rows, kc, a, lda, b, c, ldc, load_c) },
        }
    }
}

/// Computes one task's output block, K block by K block.
fn run_task(p: &Product<'_>, task: &Task) {
    let (n, kp, mr) = (p.n, p.w.kp, p.kernel.mr());
    let panels = p.w.as_slice();
    let is_amx = p.kernel.is_amx();
    if is_amx {
        // SAFETY: AMX was detected and permitted (the kernel is only chosen then).
        unsafe { amx::configure() };
    }
    let mut edge = [0.0f32; MR_MAX * NR];
    let row_blocks = task.rows.len().div_ceil(mr);
    // The blocks in the order this task reads them (K block outer, panel inner), and each one's
    // successor, whose lines the row blocks prefetch while this one computes (as the f32 GEMM).
    let blocks = (0..kp)
        .step_by(KC)
        .flat_map(|k0| task.panels.clone().map(move |panel| (k0, panel)));
    let mut next_blocks = blocks.clone().skip(1);
    for (k0, panel) in blocks {
        let kc = KC.min(kp - k0);
        let load_c = p.accumulate || k0 > 0;
        let b = &panels[panel * kp * NR + k0 * NR..][..kc * NR];
        let (col0, cols) = (panel * NR, NR.min(n - panel * NR));
        let (next_start, next_lines) = match next_blocks.next() {
            Some((k1, panel1)) => {
                let block = &panels[panel1 * kp * NR + k1 * NR..][..KC.min(kp - k1) * NR];
                (block.as_ptr().cast::<u8>(), (2 * block.len()).div_ceil(64))
            }
            None => (std::ptr::null(), 0),
        };
        for (block, r) in task.rows.clone().step_by(mr).enumerate() {
            let rows = mr.min(task.rows.end - r);
            // One prefetch point per k pair in the AVX-512-BF16 kernel (AMX and the portable
            // kernel take none).
            let prefetch = Prefetch::share(next_start, next_lines, row_blocks, block, kc / 2);
            // AMX reads a whole tile of x rows (the scratch is padded to 16).
            let rows_read = if is_amx { MR_MAX } else { rows };
            let a = &p.lhs[r * kp + k0..(r + rows_read - 1) * kp + k0 + kc];
            let c = p.out.at(r * n + col0);
            if cols == NR && (rows == mr || !is_amx) {
                // SAFETY: the kernel is available (configured above for AMX); rows
                // r..r+rows, columns col0..col0+NR of out belong to this task alone.
                unsafe { p.kernel.tile(rows, kc, a, kp, b, c, n, load_c, prefetch) };
            } else {
                // SAFETY: rows r..r+rows, columns col0..col0+cols of out belong to this task;
                // `edge` holds MR_MAX rows of NR floats; the kernel is available (configured
                // above for AMX).
                unsafe {
                    through_edge_tile(c, n, rows, cols, &mut edge, |tile, ldc| {
                        p.kernel
                            .tile(rows, kc, a, kp, b, tile, ldc, load_c, prefetch)
                    })
                };
            }
        }
    }
    if is_amx {
        // SAFETY: AMX is available.
        unsafe { amx::release() };
    }
}

/// out[m, n] = bf16(x)[m, k] · Wᵀ, or out += … when `accumulate`, on `kernel`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    kernel: Bf16Kernel,
    x: &[f32],
    m: usize,
    w: &PairPanels,
    n: usize,
    k: usize,
    out: &mut [f32],
    accumulate: bool,
) -> Result<()> {
    if !kernel.is_available() {
        return Err(Error::Msg(format!(
            "the {} GEMM kernel needs instructions this CPU lacks",
            kernel.name()
        )));
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            out.fill(0.0);
        }
        return Ok(());
    }
    let kp = w.kp;
    let threads = rayon::current_num_threads();
    let parallel = threads > 1 && m * n * k >= PARALLEL_MIN_MACS;
    let m16 = m.next_multiple_of(MR_MAX);
    with_lhs_buffer(m16 * kp, |lhs| {
        pack_lhs(x, m, k, kp, lhs, parallel);
        let product = Product {
            kernel,
            lhs,
            w,
            n,
            out: OutPtr(out.as_mut_ptr()),
            accumulate,
        };
        let tasks = plan(m, n, kernel.mr(), if parallel { threads } else { 1 });
        if parallel {
            tasks.par_iter().for_each(|t| run_task(&product, t));
        } else {
            tasks.iter().for_each(|t| run_task(&product, t));
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests;
