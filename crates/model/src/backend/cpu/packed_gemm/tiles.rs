//! What the GEMMs' run loops hand a micro-kernel call besides its operands: the share of the next
//! weight block to prefetch, and the full-width tile a narrower last panel goes through.

use super::NR;

/// The part of the next weight block one micro-kernel call pulls into L2 while it computes (one
/// prefetch per 4 k, `per_step` lines at a time): without it the first row block of every panel
/// waits on DRAM and the others leave the memory bus idle.
#[derive(Clone, Copy, Debug)]
pub(super) struct Prefetch {
    pub(super) start: *const u8,
    pub(super) lines: usize,
    pub(super) per_step: usize,
}

impl Prefetch {
    pub(super) const NONE: Prefetch = Prefetch {
        start: std::ptr::null(),
        lines: 0,
        per_step: 0,
    };

    /// The share row block `block` of `row_blocks` takes of the `lines` lines from `start` (the
    /// next weight block), spread over the `steps` prefetch points of its kernel loop.
    pub(super) fn share(
        start: *const u8,
        lines: usize,
        row_blocks: usize,
        block: usize,
        steps: usize,
    ) -> Prefetch {
        let lines_per_tile = lines.div_ceil(row_blocks.max(1));
        let first = (block * lines_per_tile).min(lines);
        Prefetch {
            start: start.wrapping_add(64 * first),
            lines: lines_per_tile.min(lines - first),
            per_step: lines_per_tile.div_ceil(steps.max(1)).clamp(1, 3),
        }
    }
}

/// Runs `tile(dst, ldc)` for a block of out narrower than a panel (`rows` rows of `cols` < NR
/// floats at `c`, `n` apart) through the full-width `edge` tile: copied in, computed, copied back.
///
/// # Safety
/// `c` addresses `rows` rows of `cols` floats `n` apart that nothing else touches; `edge` holds at
/// least `rows · NR` floats; `tile` is safe to call on `edge` with `ldc` = NR.
pub(super) unsafe fn through_edge_tile(
    c: *mut f32,
    n: usize,
    rows: usize,
    cols: usize,
    edge: &mut [f32],
    tile: impl FnOnce(*mut f32, usize),
) {
    for i in 0..rows {
        // SAFETY: row i of the block, the caller's.
        let dst = unsafe { std::slice::from_raw_parts(c.add(i * n), cols) };
        edge[i * NR..][..cols].copy_from_slice(dst);
    }
    tile(edge.as_mut_ptr(), NR);
    for i in 0..rows {
        // SAFETY: as above.
        let dst = unsafe { std::slice::from_raw_parts_mut(c.add(i * n), cols) };
        dst.copy_from_slice(&edge[i * NR..][..cols]);
    }
}
