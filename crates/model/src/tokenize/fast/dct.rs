//! Orthonormal DCT-II along time (`scipy.fft.dct(x, axis=0, norm="ortho")`) and its inverse
//! (`idct(..., norm="ortho")`, a DCT-III), as dense f64 matrix products.
//!
//! `y[k] = s_k Σ_n x[n] cos(π k (2n+1) / 2T)` with `s_0 = sqrt(1/T)`, `s_k = sqrt(2/T)`; the inverse
//! is the transpose. A naive f64 matrix DCT agrees with scipy to ~2e-15 (no rounding flips seen over
//! 7M coefficients, spec §1.2); the angle is reduced modulo 4T before `cos` so large k(2n+1) lose
//! no precision.

use std::f64::consts::PI;

use crate::backend::cpu::dispatch;

/// The T×T orthonormal DCT-II matrix, row k = frequency, column n = time step.
#[derive(Debug)]
pub struct DctPlan {
    horizon: usize,
    matrix: Vec<f64>,
}

impl DctPlan {
    /// The plan for `horizon` time steps.
    pub fn new(horizon: usize) -> Self {
        let t = horizon as f64;
        let period = 4 * horizon as u64;
        let mut matrix = vec![0.0; horizon * horizon];
        for k in 0..horizon {
            let scale = if k == 0 {
                (1.0 / t).sqrt()
            } else {
                (2.0 / t).sqrt()
            };
            for n in 0..horizon {
                let m = (k as u64 * (2 * n as u64 + 1)) % period;
                matrix[k * horizon + n] = scale * (PI * m as f64 / (2.0 * t)).cos();
            }
        }
        Self { horizon, matrix }
    }

    /// Number of time steps.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `out[k][d] = Σ_n C[k][n] x[n][d]` for a row-major (T, D) input.
    ///
    /// Uses `C[k][T-1-n] = (-1)^k C[k][n]`: even frequencies see `x[n] + x[T-1-n]`, odd ones
    /// `x[n] - x[T-1-n]`, which halves the multiplications.
    pub fn forward(&self, x: &[f64], dim: usize, out: &mut [f64]) {
        // Compiled for the widest vectors this CPU has; every output is the same plain
        // multiply-then-add sum in the same order at every width (no FMA contraction), so the
        // coefficients, and the tokens rounded from them, do not depend on the CPU.
        dispatch(
            #[inline(always)]
            || self.forward_inner(x, dim, out),
        )
    }

    #[inline(always)]
    fn forward_inner(&self, x: &[f64], dim: usize, out: &mut [f64]) {
        let t = self.horizon;
        debug_assert_eq!(x.len(), t * dim);
        let half = t / 2;
        let rows = Blocks::new(x, dim);
        let nb = rows.per_row;
        let mut sums = vec![[0.0; LANES]; half * nb];
        let mut diffs = vec![[0.0; LANES]; half * nb];
        for n in 0..half {
            for b in 0..nb {
                let (lo, hi) = (rows.at(n, b), rows.at(t - 1 - n, b));
                for j in 0..LANES {
                    sums[n * nb + b][j] = lo[j] + hi[j];
                    diffs[n * nb + b][j] = lo[j] - hi[j];
                }
            }
        }
        let folded = Folded {
            sums: &sums,
            diffs: &diffs,
            rows: &rows,
            half,
        };
        // Frequencies in pairs (an even one on the sums, the odd one after it on the differences)
        // over groups of 4 column blocks: 8 independent sums in registers, so the adds overlap
        // instead of waiting on one another.
        for k in (0..t).step_by(2) {
            if k + 1 < t {
                self.forward_blocks::<2>(&folded, k, out);
            } else {
                self.forward_blocks::<1>(&folded, k, out);
            }
        }
    }

    /// Frequencies `k..k + K` over every column block, 4 at a time, then one at a time.
    #[inline(always)]
    fn forward_blocks<const K: usize>(&self, f: &Folded<'_>, k: usize, out: &mut [f64]) {
        let mut b = 0;
        while b + 4 <= f.rows.per_row {
            self.forward_group::<K, 4>(f, k, b, out);
            b += 4;
        }
        while b < f.rows.per_row {
            self.forward_group::<K, 1>(f, k, b, out);
            b += 1;
        }
    }

    /// Frequencies `k..k + K` (k even) for column blocks `b..b + G`: each output is
    /// `Σ_{n < T/2} C[k][n] folded[n]`, then the middle row's term when T is odd, in that order.
    #[inline(always)]
    fn forward_group<const K: usize, const G: usize>(
        &self,
        f: &Folded<'_>,
        k: usize,
        b: usize,
        out: &mut [f64],
    ) {
        let t = self.horizon;
        let (nb, half, dim) = (f.rows.per_row, f.half, f.rows.dim);
        let even_row = &self.matrix[k * t..(k + 1) * t];
        let odd_row = &self.matrix[(k + K - 1) * t..(k + K) * t];
        let even = folded_sums::<G>(&even_row[..half], f.sums, nb, b);
        let odd = if K == 2 {
            folded_sums::<G>(&odd_row[..half], f.diffs, nb, b)
        } else {
            [[0.0; LANES]; G]
        };
        for g in 0..G {
            let (mut even, mut odd) = (even[g], odd[g]);
            if t % 2 == 1 {
                let middle = f.rows.at(half, b + g);
                axpy(&mut even, even_row[half], middle);
                axpy(&mut odd, odd_row[half], middle);
            }
            f.rows.store(&even, b + g, &mut out[k * dim..(k + 1) * dim]);
            if K == 2 {
                f.rows
                    .store(&odd, b + g, &mut out[(k + 1) * dim..(k + 2) * dim]);
            }
        }
    }

    /// `out[n][d] = Σ_k C[k][n] y[k][d]` (the inverse) for a row-major (T, D) input, with the
    /// same even/odd folding: `out[n] = E + O`, `out[T-1-n] = E - O`.
    pub fn inverse(&self, y: &[f64], dim: usize, out: &mut [f64]) {
        dispatch(
            #[inline(always)]
            || self.inverse_inner(y, dim, out),
        )
    }

    #[inline(always)]
    fn inverse_inner(&self, y: &[f64], dim: usize, out: &mut [f64]) {
        let t = self.horizon;
        debug_assert_eq!(y.len(), t * dim);
        let rows = Blocks::new(y, dim);
        let nb = rows.per_row;
        // Groups of 4 column blocks, an even and an odd sum each: 8 independent chains.
        for n in 0..t / 2 {
            let mut b = 0;
            while b + 4 <= nb {
                self.inverse_pair::<4>(&rows, n, b, out);
                b += 4;
            }
            while b < nb {
                self.inverse_pair::<1>(&rows, n, b, out);
                b += 1;
            }
        }
        if t % 2 == 1 {
            let mut b = 0;
            while b + 4 <= nb {
                self.inverse_middle::<4>(&rows, b, out);
                b += 4;
            }
            while b < nb {
                self.inverse_middle::<1>(&rows, b, out);
                b += 1;
            }
        }
    }

    /// Output rows n and T-1-n for column blocks `b..b + G`: `E = Σ_{k even} C[k][n] y[k]` and
    /// `O = Σ_{k odd} C[k][n] y[k]`, each in increasing k.
    #[inline(always)]
    fn inverse_pair<const G: usize>(&self, rows: &Blocks, n: usize, b: usize, out: &mut [f64]) {
        let t = self.horizon;
        let (mut even, mut odd) = ([[0.0; LANES]; G], [[0.0; LANES]; G]);
        for k in (0..t).step_by(2) {
            let c = self.matrix[k * t + n];
            for (g, acc) in even.iter_mut().enumerate() {
                axpy(acc, c, rows.at(k, b + g));
            }
        }
        for k in (1..t).step_by(2) {
            let c = self.matrix[k * t + n];
            for (g, acc) in odd.iter_mut().enumerate() {
                axpy(acc, c, rows.at(k, b + g));
            }
        }
        let dim = rows.dim;
        for g in 0..G {
            let (mut first, mut last) = ([0.0; LANES], [0.0; LANES]);
            for j in 0..LANES {
                first[j] = even[g][j] + odd[g][j];
                last[j] = even[g][j] - odd[g][j];
            }
            rows.store(&first, b + g, &mut out[n * dim..(n + 1) * dim]);
            rows.store(&last, b + g, &mut out[(t - 1 - n) * dim..(t - n) * dim]);
        }
    }

    /// The middle output row of an odd T for column blocks `b..b + G`.
    #[inline(always)]
    fn inverse_middle<const G: usize>(&self, rows: &Blocks, b: usize, out: &mut [f64]) {
        let t = self.horizon;
        let half = t / 2;
        let mut acc = [[0.0; LANES]; G];
        for k in 0..t {
            let c = self.matrix[k * t + half];
            for (g, acc) in acc.iter_mut().enumerate() {
                axpy(acc, c, rows.at(k, b + g));
            }
        }
        let dim = rows.dim;
        for (g, acc) in acc.iter().enumerate() {
            rows.store(acc, b + g, &mut out[half * dim..(half + 1) * dim]);
        }
    }
}

/// `Σ_n row[n] folded[n][b + g]` for g < G, in increasing n (G independent sums in registers).
#[inline(always)]
fn folded_sums<const G: usize>(
    row: &[f64],
    folded: &[[f64; LANES]],
    nb: usize,
    b: usize,
) -> [[f64; LANES]; G] {
    let mut acc = [[0.0; LANES]; G];
    for (n, c) in row.iter().enumerate() {
        for (g, acc) in acc.iter_mut().enumerate() {
            axpy(acc, *c, &folded[n * nb + b + g]);
        }
    }
    acc
}

/// The forward transform's folded inputs: `x[n] ± x[T-1-n]` for n < T/2, and the rows.
struct Folded<'a> {
    sums: &'a [[f64; LANES]],
    diffs: &'a [[f64; LANES]],
    rows: &'a Blocks,
    half: usize,
}

/// Columns per register block: one AVX-512 vector of f64 (two AVX2 ones).
const LANES: usize = 8;

/// A row-major (rows, dim) matrix copied into blocks of [`LANES`] columns, the last block
/// zero-padded, so every inner loop runs over whole fixed-width blocks the compiler keeps in
/// registers.
struct Blocks {
    blocks: Vec<[f64; LANES]>,
    per_row: usize,
    dim: usize,
}

impl Blocks {
    #[inline(always)]
    fn new(x: &[f64], dim: usize) -> Self {
        let per_row = dim.div_ceil(LANES);
        let mut blocks = Vec::with_capacity(x.len().div_ceil(dim.max(1)) * per_row);
        for row in x.chunks(dim.max(1)) {
            for part in row.chunks(LANES) {
                let mut block = [0.0; LANES];
                block[..part.len()].copy_from_slice(part);
                blocks.push(block);
            }
        }
        Self {
            blocks,
            per_row,
            dim,
        }
    }

    #[inline(always)]
    fn at(&self, row: usize, block: usize) -> &[f64; LANES] {
        &self.blocks[row * self.per_row + block]
    }

    /// Writes a block's real (unpadded) columns into one output row.
    #[inline(always)]
    fn store(&self, values: &[f64; LANES], block: usize, out_row: &mut [f64]) {
        let d0 = block * LANES;
        let width = LANES.min(self.dim - d0);
        out_row[d0..d0 + width].copy_from_slice(&values[..width]);
    }
}

/// `acc[j] += c · x[j]`, a multiply then an add (no FMA contraction: the result does not depend
/// on the CPU).
#[inline(always)]
fn axpy(acc: &mut [f64; LANES], c: f64, x: &[f64; LANES]) {
    for (a, v) in acc.iter_mut().zip(x) {
        *a += c * v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_example_of_the_spec() {
        // fast_state_flow.md §1.2: column 0 = 0.1..0.4, column 1 = -0.5.
        let x = [0.1, -0.5, 0.2, -0.5, 0.3, -0.5, 0.4, -0.5];
        let mut y = [0.0; 8];
        DctPlan::new(4).forward(&x, 2, &mut y);
        let want = [0.5, -1.0, -0.2230, 0.0, 0.0, 0.0, -0.01585, 0.0];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-4, "{y:?}");
        }
    }

    #[test]
    fn inverse_undoes_forward() {
        for t in [1, 2, 7, 10, 50] {
            let plan = DctPlan::new(t);
            let x: Vec<f64> = (0..t * 3)
                .map(|i| ((i * 37 % 101) as f64 - 50.0) / 17.0)
                .collect();
            let (mut y, mut back) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            plan.forward(&x, 3, &mut y);
            plan.inverse(&y, 3, &mut back);
            for (a, b) in x.iter().zip(&back) {
                assert!((a - b).abs() < 1e-12, "T = {t}");
            }
        }
    }

    /// The blocked kernels give, bit for bit, the scalar folded sums in their documented order
    /// (so neither the block grouping nor the vector width can move a rounding boundary).
    #[test]
    fn blocked_sums_are_the_scalar_sums_bit_for_bit() {
        for (t, dim) in [(50, 32), (50, 7), (11, 40), (10, 41), (1, 3), (2, 9)] {
            let plan = DctPlan::new(t);
            let c = |k: usize, n: usize| plan.matrix[k * t + n];
            let x: Vec<f64> = (0..t * dim)
                .map(|i| ((i * 7919 % 1013) as f64 - 506.0) / 311.0)
                .collect();
            let (half, odd_t) = (t / 2, t % 2 == 1);
            let (mut y, mut back) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            plan.forward(&x, dim, &mut y);
            plan.inverse(&x, dim, &mut back);
            for d in 0..dim {
                let at = |v: &[f64], n: usize| v[n * dim + d];
                for k in 0..t {
                    let mut want = 0.0;
                    for n in 0..half {
                        let folded = if k % 2 == 0 {
                            at(&x, n) + at(&x, t - 1 - n)
                        } else {
                            at(&x, n) - at(&x, t - 1 - n)
                        };
                        want += c(k, n) * folded;
                    }
                    if odd_t {
                        want += c(k, half) * at(&x, half);
                    }
                    assert_eq!(
                        y[k * dim + d].to_bits(),
                        want.to_bits(),
                        "T {t} D {dim} k {k}"
                    );
                }
                for n in 0..half {
                    let (mut even, mut odd) = (0.0, 0.0);
                    for k in (0..t).step_by(2) {
                        even += c(k, n) * at(&x, k);
                    }
                    for k in (1..t).step_by(2) {
                        odd += c(k, n) * at(&x, k);
                    }
                    assert_eq!(back[n * dim + d].to_bits(), (even + odd).to_bits());
                    assert_eq!(
                        back[(t - 1 - n) * dim + d].to_bits(),
                        (even - odd).to_bits()
                    );
                }
                if odd_t {
                    let mut middle = 0.0;
                    for k in 0..t {
                        middle += c(k, half) * at(&x, k);
                    }
                    assert_eq!(back[half * dim + d].to_bits(), middle.to_bits());
                }
            }
        }
    }

    #[test]
    fn folded_products_equal_the_plain_sums() {
        for t in [3, 10, 11, 50] {
            let plan = DctPlan::new(t);
            let x: Vec<f64> = (0..t * 2)
                .map(|i| ((i * 53 % 97) as f64 - 48.0) / 13.0)
                .collect();
            let mut y = vec![0.0; x.len()];
            plan.forward(&x, 2, &mut y);
            for k in 0..t {
                for d in 0..2 {
                    let plain: f64 = (0..t).map(|n| plan.matrix[k * t + n] * x[n * 2 + d]).sum();
                    assert!((plain - y[k * 2 + d]).abs() < 1e-12);
                }
            }
        }
    }
}
