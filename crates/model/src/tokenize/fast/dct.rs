//! Orthonormal DCT-II along time (`scipy.fft.dct(x, axis=0, norm="ortho")`) and its inverse
//! (`idct(..., norm="ortho")`, a DCT-III), as dense f64 matrix products.
//!
//! `y[k] = s_k Σ_n x[n] cos(π k (2n+1) / 2T)` with `s_0 = sqrt(1/T)`, `s_k = sqrt(2/T)`; the inverse
//! is the transpose. A naive f64 matrix DCT agrees with scipy to ~2e-15 (no rounding flips seen over
//! 7M coefficients, spec §1.2); the angle is reduced modulo 4T before `cos` so large k(2n+1) lose
//! no precision.

use std::f64::consts::PI;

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
        let t = self.horizon;
        debug_assert_eq!(x.len(), t * dim);
        let half = t / 2;
        let mut sums = vec![0.0; half * dim];
        let mut diffs = vec![0.0; half * dim];
        for n in 0..half {
            let (lo, hi) = (
                &x[n * dim..(n + 1) * dim],
                &x[(t - 1 - n) * dim..(t - n) * dim],
            );
            for d in 0..dim {
                sums[n * dim + d] = lo[d] + hi[d];
                diffs[n * dim + d] = lo[d] - hi[d];
            }
        }
        let middle = (t % 2 == 1).then(|| &x[half * dim..(half + 1) * dim]);
        for k in 0..t {
            let row = &self.matrix[k * t..(k + 1) * t];
            let acc = &mut out[k * dim..(k + 1) * dim];
            acc.iter_mut().for_each(|v| *v = 0.0);
            let folded = if k % 2 == 0 { &sums } else { &diffs };
            for n in 0..half {
                let c = row[n];
                let xs = &folded[n * dim..(n + 1) * dim];
                for (a, v) in acc.iter_mut().zip(xs) {
                    *a += c * v;
                }
            }
            if let Some(mid) = middle {
                let c = row[half];
                for (a, v) in acc.iter_mut().zip(mid) {
                    *a += c * v;
                }
            }
        }
    }

    /// `out[n][d] = Σ_k C[k][n] y[k][d]` (the inverse) for a row-major (T, D) input, with the
    /// same even/odd folding: `out[n] = E + O`, `out[T-1-n] = E - O`.
    pub fn inverse(&self, y: &[f64], dim: usize, out: &mut [f64]) {
        let t = self.horizon;
        debug_assert_eq!(y.len(), t * dim);
        let half = t / 2;
        let mut even = vec![0.0; dim];
        let mut odd = vec![0.0; dim];
        for n in 0..half {
            even.iter_mut().for_each(|v| *v = 0.0);
            odd.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..t {
                let c = self.matrix[k * t + n];
                let ys = &y[k * dim..(k + 1) * dim];
                let acc = if k % 2 == 0 { &mut even } else { &mut odd };
                for (a, v) in acc.iter_mut().zip(ys) {
                    *a += c * v;
                }
            }
            for d in 0..dim {
                out[n * dim + d] = even[d] + odd[d];
                out[(t - 1 - n) * dim + d] = even[d] - odd[d];
            }
        }
        if t % 2 == 1 {
            let acc = &mut out[half * dim..(half + 1) * dim];
            acc.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..t {
                let c = self.matrix[k * t + half];
                for (a, v) in acc.iter_mut().zip(&y[k * dim..(k + 1) * dim]) {
                    *a += c * v;
                }
            }
        }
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
