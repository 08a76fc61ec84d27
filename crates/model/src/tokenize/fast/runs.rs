//! `Word::merge_all` on runs of equal symbols: the same merges, with a run of n equal tokens
//! handled as one item.
//!
//! A FAST string is mostly long runs of one char (the zero coefficient of the high frequencies):
//! ~1600 chars form ~570 runs. BPE on a run of n copies of token a under the merge (a, a) → m
//! pairs them from the left, giving m repeated n / 2 times and, for odd n, one a after them; a
//! merge (a, b) with a ≠ b joins the last a of one run to the first b of the next. So the runs
//! can be merged as runs:
//!
//! * Ranks are taken in increasing order (a bucket per rank, as in the symbol version). A merge
//!   that makes token z ranks before every merge using z (checked at load), so a merge never
//!   creates work for its own rank or a lower one.
//! * Within one rank the merges are independent: a merge (a, b), a ≠ b, sits at a run boundary and
//!   uses one symbol on each side; two such boundaries never share a symbol (the right side of the
//!   first is b, the left side of the second a). The leftmost-first order of `merge_all` only
//!   matters inside a run of equal tokens under (a, a), and pairing from the left reproduces it. So
//!   a bucket needs no sorting.
//! * Neighbouring runs of equal tokens are always joined, so a run is maximal and a self merge
//!   sees the whole run `merge_all` would pair.
//!
//! The bucket entries are hints (a run, and whether its own pair or its boundary with the next
//! run); an entry whose run changed since it was queued is checked against the current tokens and
//! skipped when it no longer names its merge. Every change of a run or an adjacency queues the
//! new pairs it creates.

use super::bpe::{PairMap, NONE};

#[derive(Clone, Copy)]
struct Run {
    token: u32,
    count: u32,
    prev: u32,
    next: u32,
}

/// Reused per-call buffers.
#[derive(Default)]
pub(super) struct RunScratch {
    runs: Vec<Run>,
    /// The first run of the list.
    first: u32,
    /// Per rank: the first queued entry (meaningful only where `queued` has the rank's bit).
    head: Vec<u32>,
    /// One bit per rank: has queued entries. The merge loop visits only these ranks.
    queued: Vec<u64>,
    /// Queued entries: `run << 1 | boundary` (boundary: the pair of `run` and the run after it;
    /// else the run's own (a, a) pair), and the next entry of the same rank.
    entry: Vec<u32>,
    entry_next: Vec<u32>,
    /// The lowest rank the merge loop has not started: a self merge at this rank or above is
    /// still to come.
    unstarted: u32,
}

/// The merge tables `merge_runs` reads.
pub(super) struct Merges<'a> {
    /// Merge rank → (left, right, new id).
    pub(super) merges: &'a [(u32, u32, u32)],
    pub(super) pairs: &'a PairMap,
}

impl Merges<'_> {
    /// Merges the symbols `ids` and appends the resulting ids to `out`.
    pub(super) fn merge_runs(&self, ids: &[u32], s: &mut RunScratch, out: &mut Vec<u32>) {
        if ids.is_empty() {
            return;
        }
        // Runs of equal ids without a branch per symbol (whether a symbol starts a run is data,
        // so a branch on it is mispredicted often): every symbol rewrites the run it belongs to,
        // so each run's last write holds its full count.
        let blank = Run {
            token: NONE,
            count: 0,
            prev: NONE,
            next: NONE,
        };
        s.runs.clear();
        s.runs.resize(ids.len(), blank);
        let (mut k, mut count, mut token) = (0usize, 0u32, ids[0]);
        for &id in ids {
            let starts = id != token;
            k += usize::from(starts);
            count = if starts { 1 } else { count + 1 };
            token = id;
            s.runs[k] = Run {
                token,
                count,
                prev: (k as u32).wrapping_sub(1),
                next: k as u32 + 1,
            };
        }
        s.runs.truncate(k + 1);
        let last = k;
        s.runs[last].next = NONE;
        s.first = 0;
        s.head.resize(self.merges.len(), NONE);
        s.queued.clear();
        s.queued.resize(self.merges.len().div_ceil(64), 0);
        s.entry.clear();
        s.entry_next.clear();
        s.unstarted = 0;
        for k in 0..s.runs.len() as u32 {
            self.queue_self(s, k);
            self.queue_boundary(s, k);
        }
        // Ranks in increasing order; merging at one rank only queues higher ranks.
        let mut word = 0;
        while word < s.queued.len() {
            let bits = s.queued[word];
            if bits == 0 {
                word += 1;
                continue;
            }
            let rank = word * 64 + bits.trailing_zeros() as usize;
            s.queued[word] &= bits - 1;
            s.unstarted = rank as u32 + 1;
            let mut e = s.head[rank];
            let (left, right, new) = self.merges[rank];
            while e != NONE {
                let (run, boundary) = (s.entry[e as usize] >> 1, s.entry[e as usize] & 1 == 1);
                e = s.entry_next[e as usize];
                if boundary {
                    self.merge_boundary(s, run, (left, right, new));
                } else {
                    self.merge_self(s, run, (left, new));
                }
            }
        }
        let mut k = s.first;
        while k != NONE {
            let run = s.runs[k as usize];
            out.extend(std::iter::repeat_n(run.token, run.count as usize));
            k = run.next;
        }
    }

    fn push(s: &mut RunScratch, rank: u32, value: u32) {
        let (word, bit) = (rank as usize / 64, 1u64 << (rank % 64));
        let first = s.queued[word] & bit == 0;
        s.queued[word] |= bit;
        s.entry.push(value);
        s.entry_next
            .push(if first { NONE } else { s.head[rank as usize] });
        s.head[rank as usize] = (s.entry.len() - 1) as u32;
    }

    /// Queues run k's own pair when it has two or more symbols.
    fn queue_self(&self, s: &mut RunScratch, k: u32) {
        let run = s.runs[k as usize];
        if run.count >= 2 {
            let rank = self.pairs.self_rank(run.token);
            if rank != NONE {
                Self::push(s, rank, k << 1);
            }
        }
    }

    /// Queues the pair of run k's last symbol and the next run's first, unless a side is sure to
    /// be rewritten first by its own (a, a) merge, which queues its boundaries again (see
    /// `merge_boundary` for a side that loses the merge): such an entry could only expire, and
    /// skipping it saves a quarter of the queue (1300 → 1000 entries on a (50, 32) FAST chunk).
    fn queue_boundary(&self, s: &mut RunScratch, k: u32) {
        let run = s.runs[k as usize];
        if run.next == NONE {
            return;
        }
        let next = s.runs[run.next as usize];
        let rank = self.pairs.rank(run.token, next.token);
        if rank == NONE {
            return;
        }
        let self_merges_first = |side: Run| {
            let own = self.pairs.self_rank(side.token);
            side.count >= 2 && own < rank && own >= s.unstarted
        };
        if !self_merges_first(run) && !self_merges_first(next) {
            Self::push(s, rank, k << 1 | 1);
        }
    }

    /// (a, a) → m on run k (if it is still a run of two or more a's): m × ⌊n/2⌋, then a if n is odd.
    fn merge_self(&self, s: &mut RunScratch, k: u32, (a, m): (u32, u32)) {
        let run = s.runs[k as usize];
        if run.count < 2 || run.token != a {
            return; // expired entry
        }
        s.runs[k as usize].token = m;
        s.runs[k as usize].count = run.count / 2;
        if run.count % 2 == 1 {
            let odd = self.insert_after(s, k, a);
            self.queue_boundary(s, odd);
        }
        let k = self.join_neighbours(s, k);
        self.queue_changed(s, k);
    }

    /// (a, b) → m at the boundary of run k (its last a) and the next run (its first b).
    fn merge_boundary(&self, s: &mut RunScratch, k: u32, (a, b, m): (u32, u32, u32)) {
        let run = s.runs[k as usize];
        if run.count == 0 || run.token != a || run.next == NONE {
            return;
        }
        let right = run.next;
        if s.runs[right as usize].token != b {
            return; // expired entry
        }
        let new = self.insert_after(s, k, m);
        s.runs[k as usize].count -= 1;
        s.runs[right as usize].count -= 1;
        let (left_count, right_count) = (s.runs[k as usize].count, s.runs[right as usize].count);
        if left_count == 0 {
            Self::unlink(s, k);
        }
        if right_count == 0 {
            Self::unlink(s, right);
        }
        let new = self.join_neighbours(s, new);
        self.queue_changed(s, new);
        // A side left with one symbol has no (a, a) merge to come, so its boundary on the far
        // side, which `queue_boundary` may have skipped waiting for that merge, is queued now.
        if left_count == 1 {
            let prev = s.runs[k as usize].prev;
            if prev != NONE {
                self.queue_boundary(s, prev);
            }
        }
        if right_count == 1 {
            self.queue_boundary(s, right);
        }
    }

    /// Queues what run k's change created: its own pair, and the boundaries on both sides.
    fn queue_changed(&self, s: &mut RunScratch, k: u32) {
        self.queue_self(s, k);
        self.queue_boundary(s, k);
        let prev = s.runs[k as usize].prev;
        if prev != NONE {
            self.queue_boundary(s, prev);
        }
    }

    /// A new run of one `token` right after run k; returns its index.
    fn insert_after(&self, s: &mut RunScratch, k: u32, token: u32) -> u32 {
        let id = s.runs.len() as u32;
        let next = s.runs[k as usize].next;
        s.runs.push(Run {
            token,
            count: 1,
            prev: k,
            next,
        });
        s.runs[k as usize].next = id;
        if next != NONE {
            s.runs[next as usize].prev = id;
        }
        id
    }

    /// Takes run k out of the list (its count is 0).
    fn unlink(s: &mut RunScratch, k: u32) {
        let Run { prev, next, .. } = s.runs[k as usize];
        if prev != NONE {
            s.runs[prev as usize].next = next;
        } else {
            s.first = next;
        }
        if next != NONE {
            s.runs[next as usize].prev = prev;
        }
        s.runs[k as usize].count = 0;
    }

    /// Joins run k with equal-token neighbours; returns the run that holds them now.
    fn join_neighbours(&self, s: &mut RunScratch, mut k: u32) -> u32 {
        let prev = s.runs[k as usize].prev;
        if prev != NONE && s.runs[prev as usize].token == s.runs[k as usize].token {
            s.runs[prev as usize].count += s.runs[k as usize].count;
            Self::unlink(s, k);
            k = prev;
        }
        let next = s.runs[k as usize].next;
        if next != NONE && s.runs[next as usize].token == s.runs[k as usize].token {
            s.runs[k as usize].count += s.runs[next as usize].count;
            Self::unlink(s, next);
        }
        k
    }
}
