//! Linear-layer GEMM on weights packed once at load: out[M, N] (+)= x[M, K] · Wᵀ for a torch
//! Linear weight W [N, K].
//!
//! **Layout.** W is cut into panels of [`NR`] = 48 output features. Panel p holds, for each k in
//! order, the 48 values W[48p + j, k] side by side ([K, 48], zero-padded past N), 64-byte
//! aligned. Any K-range of a panel is then one contiguous block, which is what the micro-kernel
//! streams: per k, one 192-byte row of the panel and a broadcast of each x row. bf16 weights keep
//! the same layout in bf16 and are widened one [KC, 48] block at a time, so they cost no more
//! memory than the checkpoint.
//!
//! **Blocking** (BLIS's loop nest with B packed ahead of time and x packed per call):
//! ```text
//! task = (rows of x, range of panels), one rayon job
//!   for each K block of KC           x[rows, KC] packed, stays in L2 (≤ 768 KiB)
//!     for each panel of the task     W block [KC, 48] = 48 KiB, stays in L1 across the row blocks
//!       for each block of MR rows    one micro-kernel call: MR×48 accumulators in registers
//! ```
//! A task's output block [rows, panels·48] is sized to stay in L2 while the K blocks revisit it.
//!
//! **Accumulation** is blocked: each K block's products are summed from zero (one FMA per k,
//! k ascending) and the block's sum is then added to `out`, so rounding grows with KC plus the
//! number of blocks instead of with K (at K = 6144 a single running sum drifted twice as far from
//! float64 as MKL; see `tests/real_width.rs`).
//!
//! **Determinism.** Every output element is summed in one fixed order (from 0, or from `out`
//! when accumulating; K blocks ascending) whatever the task split, row block or kernel, so
//! results are bit-identical for any thread count and across the three kernels.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
pub(crate) mod bf16_compute;
mod scalar;
mod tiles;

use tiles::{through_edge_tile, Prefetch};

use crate::{DType, Error, Result};
use half::bf16;
use rayon::prelude::*;
use std::cell::RefCell;
use std::ops::Range;

/// Output features per panel: three 16-lane AVX-512 vectors.
pub(crate) const NR: usize = 48;
/// K block: a [KC, NR] f32 weight block is 48 KiB, the L1 data cache of this core.
const KC: usize = 256;
/// Most rows of x one task covers: x[MC, KC] packed is 768 KiB of the 2 MiB L2.
const MC: usize = 768;
/// Target size of one task's output block, revisited once per K block (L2-resident).
const OUT_BLOCK_BYTES: usize = 512 << 10;
/// Jobs per rayon thread: enough for work stealing to even out a time-sliced vCPU.
const TASKS_PER_THREAD: usize = 4;
/// Below this many multiply-adds a product runs on the calling thread: the fork/join costs more.
const PARALLEL_MIN_MACS: usize = 1 << 18;

/// The most rows any kernel takes per call.
const MR_MAX: usize = 8;
#[cfg(target_arch = "x86_64")]
const _: () = assert!(avx512::MR <= MR_MAX && avx2::MR <= MR_MAX);
const _: () = assert!(scalar::MR <= MR_MAX && NR.is_multiple_of(16));

/// The environment variable that forces the f32 kernel.
pub(crate) const F32_KERNEL_ENV: &str = "INTERNVLA_F32_KERNEL";

/// Which micro-kernel computes the tiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// AVX-512F: 8 rows × 48 columns.
    Avx512,
    /// AVX2 + FMA: 6 rows × 16 columns, three times across the panel.
    Avx2,
    /// Portable Rust: 4 rows × 48 columns.
    Scalar,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub(crate) fn detect() -> Kernel {
        [Kernel::Avx512, Kernel::Avx2]
            .into_iter()
            .find(|k| k.is_available())
            .unwrap_or(Kernel::Scalar)
    }

    /// The kernel f32 products use: `INTERNVLA_F32_KERNEL` (`avx512`, `avx2`, `scalar`) when
    /// set, else [`Kernel::detect`]. A name this CPU cannot run is an error at the first product.
    pub(crate) fn selected() -> Result<Kernel> {
        static CHOICE: std::sync::OnceLock<std::result::Result<Kernel, String>> =
            std::sync::OnceLock::new();
        CHOICE
            .get_or_init(|| match std::env::var(F32_KERNEL_ENV) {
                Err(_) => Ok(Kernel::detect()),
                Ok(name) => match Kernel::ALL.into_iter().find(|k| k.name() == name.trim()) {
                    None => Err(format!(
                        "{F32_KERNEL_ENV}={name:?}: expected one of avx512, avx2, scalar"
                    )),
                    Some(k) if k.is_available() => Ok(k),
                    Some(_) => Err(format!(
                        "{F32_KERNEL_ENV}={name}: this CPU lacks its instructions"
                    )),
                },
            })
            .clone()
            .map_err(Error::Msg)
    }

    /// Every kernel, fastest first.
    pub(crate) const ALL: [Kernel; 3] = [Kernel::Avx512, Kernel::Avx2, Kernel::Scalar];

    /// The name `INTERNVLA_F32_KERNEL` takes.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Kernel::Avx512 => "avx512",
            Kernel::Avx2 => "avx2",
            Kernel::Scalar => "scalar",
        }
    }

    /// Whether this CPU has the instructions the kernel needs.
    pub(crate) fn is_available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            Kernel::Scalar => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// Rows per micro-kernel call, which is also the height x is packed in.
    fn mr(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => avx512::MR,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => avx2::MR,
            _ => scalar::MR,
        }
    }

    /// c[rows, NR] = (load_c ? c : 0) + a · b for a packed [kc][rows] and b a [kc][NR] panel block.
    ///
    /// # Safety
    /// The kernel is available, and `c` addresses `rows` rows of `NR` writable floats `ldc` apart
    /// that nothing else touches during the call.
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        self,
        rows: usize,
        kc: usize,
        a: &[f32],
        b: &[f32],
        c: *mut f32,
        ldc: usize,
        load_c: bool,
        prefetch: Prefetch,
    ) {
        debug_assert!(
            (1..=self.mr()).contains(&rows) && a.len() == rows * kc && b.len() == kc * NR
        );
        let _ = prefetch;
        match self {
            // SAFETY (both arms): availability and `c` are the caller's; the lengths of a and b
            // were just checked against what the kernel reads (prefetches never fault).
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe {
                avx512::tile(rows, kc, a.as_ptr(), b.as_ptr(), c, ldc, load_c, prefetch)
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe {
                avx2::tile(rows, kc, a.as_ptr(), b.as_ptr(), c, ldc, load_c, prefetch)
            },
            // SAFETY: `c` is the caller's.
            _ => unsafe { scalar::tile(rows, kc, a, b, c, ldc, load_c) },
        }
    }
}

/// One 64-byte cache line of f32, so the vector loads of a panel row never straddle two lines.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([f32; 16]);

/// A zero-initialised f32 buffer that starts on a cache-line boundary.
#[derive(Clone)]
struct AlignedF32 {
    lines: Vec<CacheLine>,
    len: usize,
}

impl AlignedF32 {
    fn zeroed(len: usize) -> Self {
        AlignedF32 {
            lines: vec![CacheLine([0.0; 16]); len.div_ceil(16)],
            len,
        }
    }
    fn as_slice(&self) -> &[f32] {
        // SAFETY: `CacheLine` is repr(C) over [f32; 16] with no padding (size 64 = 16·4), so the
        // lines are `16 · lines.len() ≥ len` contiguous, initialised f32.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<f32>(), self.len) }
    }
    fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in `as_slice`, borrowed mutably through `self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<f32>(), self.len) }
    }
}

#[derive(Clone)]
enum Panels {
    F32(AlignedF32),
    /// Stored bf16, widened to f32 per block: f32 compute.
    BF16(Vec<bf16>),
    /// Stored bf16 in pairs for the bf16-compute kernels of the fast mode
    /// ([`bf16_compute`]: x rounded to bf16, products accumulated in f32).
    Bf16Compute(bf16_compute::PairPanels),
}

/// A torch Linear weight W [N, K] (f32 or bf16) in the panel layout of [`gemm_packed`]. It
/// replaces the row-major copy (same size up to padding N to a multiple of [`NR`]).
#[derive(Clone)]
pub(crate) struct PackedWeight {
    n: usize,
    k: usize,
    panels: Panels,
}

impl std::fmt::Debug for PackedWeight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "PackedWeight([{}, {}], {})",
            self.n,
            self.k,
            self.dtype()
        )
    }
}

/// Copies row-major W [n, k] into panels `dst` ([n_panels][k][NR], padding left as is).
fn pack_panels<T: Copy + Send + Sync>(w: &[T], n: usize, k: usize, dst: &mut [T]) {
    if k == 0 {
        return;
    }
    dst.par_chunks_mut(k * NR)
        .enumerate()
        .for_each(|(p, panel)| {
            for j in 0..NR.min(n - p * NR) {
                for (kk, v) in w[(p * NR + j) * k..][..k].iter().enumerate() {
                    panel[kk * NR + j] = *v;
                }
            }
        });
}

/// The inverse of [`pack_panels`].
fn unpack_panels<T: Copy + Default + Send + Sync>(panels: &[T], n: usize, k: usize) -> Vec<T> {
    let mut w = vec![T::default(); n * k];
    if k == 0 {
        return w;
    }
    w.par_chunks_mut(k).enumerate().for_each(|(col, row)| {
        let panel = &panels[(col / NR) * k * NR..][..k * NR];
        for (kk, v) in row.iter_mut().enumerate() {
            *v = panel[kk * NR + col % NR];
        }
    });
    w
}

impl PackedWeight {
    fn check_len(len: usize, n: usize, k: usize) -> Result<()> {
        if n.checked_mul(k) != Some(len) {
            return Err(Error::Shape(format!(
                "cannot pack {len} weight values as [{n}, {k}]"
            )));
        }
        Ok(())
    }

    /// Packs a row-major f32 W [n, k].
    pub(crate) fn from_f32(w: &[f32], n: usize, k: usize) -> Result<Self> {
        Self::check_len(w.len(), n, k)?;
        let mut buf = AlignedF32::zeroed(n.div_ceil(NR) * NR * k);
        pack_panels(w, n, k, buf.as_mut_slice());
        Ok(PackedWeight {
            n,
            k,
            panels: Panels::F32(buf),
        })
    }

    /// Packs a row-major bf16 W [n, k], kept in bf16.
    pub(crate) fn from_bf16(w: &[bf16], n: usize, k: usize) -> Result<Self> {
        Self::check_len(w.len(), n, k)?;
        let mut buf = vec![bf16::ZERO; n.div_ceil(NR) * NR * k];
        pack_panels(w, n, k, &mut buf);
        Ok(PackedWeight {
            n,
            k,
            panels: Panels::BF16(buf),
        })
    }

    /// Packs a row-major bf16 W [n, k] for the bf16-compute kernels (the fast mode): every
    /// product through this weight rounds x to bf16 and accumulates in f32.
    pub(crate) fn for_bf16_compute(w: &[bf16], n: usize, k: usize) -> Result<Self> {
        Self::check_len(w.len(), n, k)?;
        Ok(PackedWeight {
            n,
            k,
            panels: Panels::Bf16Compute(bf16_compute::PairPanels::pack(w, n, k)),
        })
    }

    /// Whether products through this weight compute in bf16.
    pub(crate) fn computes_in_bf16(&self) -> bool {
        matches!(self.panels, Panels::Bf16Compute(_))
    }

    /// Output features N.
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// Input features K.
    pub(crate) fn k(&self) -> usize {
        self.k
    }

    /// Element type of the stored values.
    pub(crate) fn dtype(&self) -> DType {
        match self.panels {
            Panels::F32(_) => DType::F32,
            Panels::BF16(_) | Panels::Bf16Compute(_) => DType::BF16,
        }
    }

    /// The row-major [n, k] weight as f32 (bf16 widened).
    pub(crate) fn to_f32_row_major(&self) -> Vec<f32> {
        match &self.panels {
            Panels::F32(buf) => unpack_panels(buf.as_slice(), self.n, self.k),
            Panels::BF16(v) => unpack_panels(v, self.n, self.k)
                .into_iter()
                .map(bf16::to_f32)
                .collect(),
            Panels::Bf16Compute(p) => p
                .unpack(self.n, self.k)
                .into_iter()
                .map(bf16::to_f32)
                .collect(),
        }
    }

    /// The row-major [n, k] weight as bf16 when it is stored in bf16 (lossless).
    pub(crate) fn to_bf16_row_major(&self) -> Option<Vec<bf16>> {
        match &self.panels {
            Panels::F32(_) => None,
            Panels::BF16(v) => Some(unpack_panels(v, self.n, self.k)),
            Panels::Bf16Compute(p) => Some(p.unpack(self.n, self.k)),
        }
    }

    /// Bytes of the panels (padding included).
    #[cfg(test)]
    pub(crate) fn size_in_bytes(&self) -> usize {
        match &self.panels {
            Panels::F32(buf) => std::mem::size_of_val(buf.as_slice()),
            Panels::BF16(v) => std::mem::size_of_val(v.as_slice()),
            Panels::Bf16Compute(p) => p.size_in_bytes(),
        }
    }

    /// Row `row` of W (output feature `row`, all k) into `out`, widened to f32.
    pub(crate) fn row_into(&self, row: usize, out: &mut [f32]) {
        let base = (row / NR) * self.k * NR + row % NR;
        match &self.panels {
            Panels::F32(buf) => out
                .iter_mut()
                .zip(buf.as_slice()[base..].iter().step_by(NR))
                .for_each(|(o, v)| *o = *v),
            Panels::BF16(v) => out
                .iter_mut()
                .zip(v[base..].iter().step_by(NR))
                .for_each(|(o, v)| *o = v.to_f32()),
            Panels::Bf16Compute(p) => out
                .iter_mut()
                .enumerate()
                .for_each(|(kk, o)| *o = p.get(row, kk).to_f32()),
        }
    }
}

/// Whether [`gemm_packed`] beats faer for a weight of this shape, measured on the shapes of the
/// model (M = 50…612). Narrow layers (N < 2 panels) would waste most of a panel on padding.
pub(crate) fn is_faster_than_faer(n: usize, k: usize) -> bool {
    n >= 2 * NR && k >= 64
}

thread_local! {
    /// The packed x of the last call on this thread, kept to avoid page-faulting a fresh
    /// megabyte-sized allocation on every call.
    static LHS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` on a scratch buffer of `len` floats (contents unspecified).
fn with_lhs_buffer<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    LHS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            if buf.len() < len {
                buf.resize(len, 0.0);
            }
            f(&mut buf[..len])
        }
        // Re-entered: this thread is a rayon worker that picked up another product while it
        // waited inside one.
        Err(_) => f(&mut vec![0.0; len]),
    })
}

/// Packs x [m, k] into `dst` as K blocks of KC (offset k0·m), each holding the MR-row blocks
/// (offset r·kc) as [kc][rows]: one micro-kernel call reads its x block front to back.
fn pack_lhs(x: &[f32], m: usize, k: usize, mr: usize, dst: &mut [f32], parallel: bool) {
    let pack_block = |(kb, block): (usize, &mut [f32])| {
        let (k0, kc) = (kb * KC, block.len() / m);
        for r in (0..m).step_by(mr) {
            let rows = mr.min(m - r);
            let dst = &mut block[r * kc..][..rows * kc];
            for i in 0..rows {
                for (p, v) in x[(r + i) * k + k0..][..kc].iter().enumerate() {
                    dst[p * rows + i] = *v;
                }
            }
        }
    };
    if parallel {
        dst.par_chunks_mut(KC * m).enumerate().for_each(pack_block);
    } else {
        dst.chunks_mut(KC * m).enumerate().for_each(pack_block);
    }
}

/// One rayon job: rows × panels of the output.
#[derive(Clone, Debug, PartialEq)]
struct Task {
    rows: Range<usize>,
    panels: Range<usize>,
}

/// Splits the product into tasks whose x slice and output block stay in L2, and (in parallel)
/// into enough of them for every thread to get several.
fn plan(m: usize, n: usize, mr: usize, threads: usize) -> Vec<Task> {
    let n_panels = n.div_ceil(NR);
    let want = if threads > 1 {
        threads * TASKS_PER_THREAD
    } else {
        1
    };
    // Rows: at most MC per task, and split further when there are too few panels to go round.
    let row_tasks = m
        .div_ceil(MC)
        .max(want.div_ceil(n_panels))
        .min(m.div_ceil(mr));
    let row_chunk = m.div_ceil(row_tasks).next_multiple_of(mr);
    let row_tasks = m.div_ceil(row_chunk);
    // Panels: the output block within OUT_BLOCK_BYTES, enough tasks, and groups of equal size.
    let by_cache = (OUT_BLOCK_BYTES / (row_chunk * NR * 4)).max(1);
    let by_balance = (n_panels * row_tasks / want).max(1);
    let groups = n_panels.div_ceil(by_cache.min(by_balance));
    let panels_per_task = n_panels.div_ceil(groups);
    let mut tasks = Vec::new();
    for r0 in (0..m).step_by(row_chunk) {
        for p0 in (0..n_panels).step_by(panels_per_task) {
            tasks.push(Task {
                rows: r0..m.min(r0 + row_chunk),
                panels: p0..n_panels.min(p0 + panels_per_task),
            });
        }
    }
    tasks
}

/// The output pointer shared by the tasks, which write disjoint [rows, panel] blocks of it.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);
// SAFETY: tasks write disjoint elements (see `run_task`), and the buffer outlives the scope of
// the parallel loop that uses it.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// Element `offset` (a method, so closures capture the whole Send + Sync wrapper).
    fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// The inputs every task shares.
struct Product<'a> {
    kernel: Kernel,
    lhs: &'a [f32],
    w: &'a PackedWeight,
    m: usize,
    out: OutPtr,
    accumulate: bool,
}

fn widen_bf16(src: &[bf16], dst: &mut [f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = f32::from_bits(u32::from(s.to_bits()) << 16);
    }
}

impl PackedWeight {
    /// Bytes of the block [k0, k0 + kc) of `panel` as stored, and their address.
    fn block_bytes(&self, panel: usize, k0: usize, kc: usize) -> (*const u8, usize) {
        let offset = panel * self.k * NR + k0 * NR;
        match &self.panels {
            Panels::F32(buf) => (buf.as_slice()[offset..].as_ptr().cast(), kc * NR * 4),
            Panels::BF16(v) => (v[offset..].as_ptr().cast(), kc * NR * 2),
            // The bf16-compute driver never asks (it has its own loop).
            Panels::Bf16Compute(_) => (std::ptr::null(), 0),
        }
    }
}

/// Computes one task's output block, K block by K block.
fn run_task(p: &Product<'_>, task: &Task) {
    let (n, k, mr) = (p.w.n, p.w.k, p.kernel.mr());
    let mut widened = AlignedF32::zeroed(if matches!(p.w.panels, Panels::BF16(_)) {
        KC * NR
    } else {
        0
    });
    // The last panel's valid columns go through this full-width tile.
    let mut edge = [0.0f32; MR_MAX * NR];
    let row_blocks = task.rows.len().div_ceil(mr);
    // The blocks in the order this task reads them: K block outer, panel inner.
    let blocks = (0..k)
        .step_by(KC)
        .flat_map(|k0| task.panels.clone().map(move |panel| (k0, panel)));
    let mut next_blocks = blocks.clone().skip(1);
    for (k0, panel) in blocks {
        let kc = KC.min(k - k0);
        let lhs = &p.lhs[k0 * p.m..][..kc * p.m];
        let load_c = p.accumulate || k0 > 0;
        let offset = panel * k * NR + k0 * NR;
        let b: &[f32] = match &p.w.panels {
            Panels::F32(buf) => &buf.as_slice()[offset..][..kc * NR],
            Panels::BF16(v) => {
                widen_bf16(&v[offset..][..kc * NR], widened.as_mut_slice());
                &widened.as_slice()[..kc * NR]
            }
            Panels::Bf16Compute(_) => {
                unreachable!("bf16-compute weights take gemm_packed's bf16 path")
            }
        };
        // The next block's lines, shared out over this block's row blocks.
        let (next_start, next_lines) = match next_blocks.next() {
            Some((k1, panel1)) => {
                let (start, bytes) = p.w.block_bytes(panel1, k1, KC.min(k - k1));
                (start, bytes.div_ceil(64))
            }
            None => (std::ptr::null(), 0),
        };
        let (col0, cols) = (panel * NR, NR.min(n - panel * NR));
        for (block, r) in task.rows.clone().step_by(mr).enumerate() {
            let rows = mr.min(task.rows.end - r);
            let a = &lhs[r * kc..][..rows * kc];
            let c = p.out.at(r * n + col0);
            // One prefetch point per 4 k in the kernels.
            let prefetch = Prefetch::share(next_start, next_lines, row_blocks, block, kc / 4);
            if cols == NR {
                // SAFETY: `p.kernel` was checked available; rows r..r+rows, columns
                // col0..col0+NR lie inside out [m, n] and belong to this task alone.
                unsafe { p.kernel.tile(rows, kc, a, b, c, n, load_c, prefetch) };
            } else {
                // SAFETY: rows r..r+rows, columns col0..col0+cols of out belong to this task;
                // `edge` holds MR_MAX ≥ rows rows of NR floats; the kernel was checked available.
                unsafe {
                    through_edge_tile(c, n, rows, cols, &mut edge, |tile, ldc| {
                        p.kernel.tile(rows, kc, a, b, tile, ldc, load_c, prefetch)
                    })
                };
            }
        }
    }
}

/// out[m, n] = x[m, k] · Wᵀ, or out += x · Wᵀ when `accumulate`, on the fastest kernel.
pub(crate) fn gemm_packed(
    x: &[f32],
    m: usize,
    w: &PackedWeight,
    out: &mut [f32],
    accumulate: bool,
) -> Result<()> {
    gemm_packed_with(Kernel::selected()?, x, m, w, out, accumulate)
}

/// [`gemm_packed`] on a chosen f32 kernel (tests compare the kernels with each other); a weight
/// packed for bf16 compute takes the selected bf16 kernel instead.
pub(crate) fn gemm_packed_with(
    kernel: Kernel,
    x: &[f32],
    m: usize,
    w: &PackedWeight,
    out: &mut [f32],
    accumulate: bool,
) -> Result<()> {
    let (n, k) = (w.n, w.k);
    if x.len() != m * k || out.len() != m * n {
        return Err(Error::Shape(format!(
            "packed linear: x has {} values for [{m}, {k}], out {} for [{m}, {n}]",
            x.len(),
            out.len()
        )));
    }
    if let Panels::Bf16Compute(p) = &w.panels {
        // The fast mode's weights choose their own kernel family (the f32 `kernel` does not apply).
        let kernel = bf16_compute::Bf16Kernel::selected()?;
        return bf16_compute::gemm(kernel, x, m, p, n, k, out, accumulate);
    }
    if !kernel.is_available() {
        return Err(Error::Msg(format!(
            "the {kernel:?} GEMM kernel needs instructions this CPU lacks"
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
    let threads = rayon::current_num_threads();
    let parallel = threads > 1 && m * n * k >= PARALLEL_MIN_MACS;
    let mr = kernel.mr();
    with_lhs_buffer(m * k, |lhs| {
        pack_lhs(x, m, k, mr, lhs, parallel);
        let product = Product {
            kernel,
            lhs,
            w,
            m,
            out: OutPtr(out.as_mut_ptr()),
            accumulate,
        };
        let tasks = plan(m, n, mr, if parallel { threads } else { 1 });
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
