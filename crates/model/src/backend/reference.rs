//! Plain scalar references of the fused kernels, written for clarity, not speed. Tests compare the
//! backends against these; nothing in the model calls them.

/// c[m, n] = a[m, k] · b[k, n] (or b stored [n, k] when `rhs_transposed`), f64 accumulation.
pub fn matmul(
    a: &[f32],
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    rhs_transposed: bool,
) -> Vec<f32> {
    let mut c = vec![0.0f32; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0.0f64;
            for p in 0..k {
                let bv = if rhs_transposed {
                    b[j * k + p]
                } else {
                    b[p * n + j]
                };
                acc += a[i * k + p] as f64 * bv as f64;
            }
            c[i * n + j] = acc as f32;
        }
    }
    c
}

/// Attention over token-major q [lq, h, d], k [lk, hkv, d], v [lk, hkv, dv] with a visibility
/// predicate `visible(i, j)`; fully hidden rows give zeros.
#[allow(clippy::too_many_arguments)]
pub fn attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    lq: usize,
    lk: usize,
    heads: usize,
    kv_heads: usize,
    d: usize,
    dv: usize,
    scale: f32,
    visible: impl Fn(usize, usize) -> bool,
) -> Vec<f32> {
    let mut out = vec![0.0f32; lq * heads * dv];
    for h in 0..heads {
        let kvh = h / (heads / kv_heads);
        for i in 0..lq {
            let mut scores = vec![f64::NEG_INFINITY; lk];
            for (j, s) in scores.iter_mut().enumerate() {
                if visible(i, j) {
                    let dot: f64 = (0..d)
                        .map(|x| {
                            q[(i * heads + h) * d + x] as f64
                                * k[(j * kv_heads + kvh) * d + x] as f64
                        })
                        .sum();
                    *s = dot * scale as f64;
                }
            }
            let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if max == f64::NEG_INFINITY {
                continue;
            }
            let e: Vec<f64> = scores.iter().map(|s| (s - max).exp()).collect();
            let sum: f64 = e.iter().sum();
            for x in 0..dv {
                let acc: f64 = (0..lk)
                    .map(|j| e[j] * v[(j * kv_heads + kvh) * dv + x] as f64)
                    .sum();
                out[(i * heads + h) * dv + x] = (acc / sum) as f32;
            }
        }
    }
    out
}

/// The gated delta rule as its defining matrix recurrence, per value head h (key head
/// h / (hv/hk)): S_t = e^{g_t} (I − β_t k_t k_tᵀ) S_{t−1} + β_t k_t v_tᵀ, o_t = S_tᵀ q_t, in f64.
/// Returns (o [len, hv, dv], S [hv, dk, dv]).
#[allow(clippy::too_many_arguments)]
pub fn gated_delta_rule(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    g: &[f32],
    beta: &[f32],
    state: Option<&[f32]>,
    len: usize,
    hk: usize,
    hv: usize,
    dk: usize,
    dv: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut out = vec![0.0f32; len * hv * dv];
    let mut final_state = vec![0.0f32; hv * dk * dv];
    for h in 0..hv {
        let kh = h / (hv / hk);
        let mut s: Vec<f64> = match state {
            Some(st) => st[h * dk * dv..(h + 1) * dk * dv]
                .iter()
                .map(|&x| x as f64)
                .collect(),
            None => vec![0.0; dk * dv],
        };
        for t in 0..len {
            let kt: Vec<f64> = (0..dk).map(|i| k[(t * hk + kh) * dk + i] as f64).collect();
            let qt: Vec<f64> = (0..dk).map(|i| q[(t * hk + kh) * dk + i] as f64).collect();
            let vt: Vec<f64> = (0..dv).map(|j| v[(t * hv + h) * dv + j] as f64).collect();
            let (gt, bt) = ((g[t * hv + h] as f64).exp(), beta[t * hv + h] as f64);
            // (I − β k kᵀ) S: subtract β k (kᵀ S).
            let kts: Vec<f64> = (0..dv)
                .map(|j| (0..dk).map(|i| kt[i] * s[i * dv + j]).sum())
                .collect();
            let mut next = vec![0.0f64; dk * dv];
            for i in 0..dk {
                for j in 0..dv {
                    next[i * dv + j] =
                        gt * (s[i * dv + j] - bt * kt[i] * kts[j]) + bt * kt[i] * vt[j];
                }
            }
            s = next;
            for j in 0..dv {
                out[(t * hv + h) * dv + j] =
                    (0..dk).map(|i| qt[i] * s[i * dv + j]).sum::<f64>() as f32;
            }
        }
        for (o, x) in final_state[h * dk * dv..(h + 1) * dk * dv]
            .iter_mut()
            .zip(&s)
        {
            *o = *x as f32;
        }
    }
    (out, final_state)
}

/// Depthwise causal conv over [len, c] with weight [c, kernel], zero history, then SiLU.
pub fn causal_conv1d_silu(x: &[f32], w: &[f32], len: usize, c: usize, kernel: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; len * c];
    for t in 0..len {
        for ch in 0..c {
            let mut acc = 0.0f64;
            for j in 0..kernel {
                // Tap j multiplies the input at time t − (kernel − 1) + j.
                let src = t as isize - (kernel as isize - 1) + j as isize;
                if src >= 0 {
                    acc += w[ch * kernel + j] as f64 * x[src as usize * c + ch] as f64;
                }
            }
            let a = acc as f32;
            out[t * c + ch] = a / (1.0 + (-a).exp());
        }
    }
    out
}
