//! The gated delta rule (Gated DeltaNet core), per value head h reading key head h / (Hv/Hk):
//!
//!   S_t = e^{g_t} (I − β_t k_t k_tᵀ) S_{t−1} + β_t k_t v_tᵀ,   o_t = S_tᵀ q_t,   S ∈ R^{Dk×Dv}.
//!
//! Two evaluations: the token recurrence (the reference, and what decode uses) and the chunked
//! WY/UT form (transformers' `torch_chunk_gated_delta_rule`, fla's `chunk_gated_delta_rule`),
//! which turns each chunk of C tokens into small matrix products. Heads run in parallel.
//!
//! **Denormals.** The decays e^{G_i−G_j} and e^{G} shrink geometrically along a chunk and the
//! state S decays across chunks, so products of them fall below f32's normal range (1.2e-38)
//! routinely; x86 cores compute each such denormal operand or result through a microcode assist
//! (~100× slower), which made this kernel 3–4× slower inside a real layer than on benign inputs.
//! Each head therefore runs with denormal results flushed to zero and denormal inputs read as zero
//! ([`flushing_denormals`]). Only values below 1.2e-38 change (to 0), against outputs and states of
//! order 1e-3…1e2 and a 1e-4 tolerance, which is why PyTorch's own answer is matched as before.

use super::gemm::matmul_f32;
use crate::backend::DeltaRuleDims;
use faer::Par;
use rayon::prelude::*;

/// One head's inputs gathered contiguous: q, k [len, dk], v [len, dv], g, beta [len].
struct HeadInputs {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    g: Vec<f32>,
    beta: Vec<f32>,
}

/// Runs `f` on this thread with f32/f64 denormal results flushed to zero and denormal inputs read
/// as zero, and puts the thread's floating-point mode back as it was afterwards.
#[cfg(any(target_arch = "x86", target_arch = "x86_64", target_arch = "aarch64"))]
fn flushing_denormals<T>(f: impl FnOnce() -> T) -> T {
    // SAFETY: the mode only changes how values below the normal range compute (to 0), and it is
    // restored when `f` returns (or unwinds: the crate's guard restores it on drop). Code inside
    // `f` never depends on denormal results.
    unsafe { no_denormals::no_denormals(f) }
}

/// Elsewhere the floating-point mode is left alone.
#[cfg(not(any(target_arch = "x86", target_arch = "x86_64", target_arch = "aarch64")))]
fn flushing_denormals<T>(f: impl FnOnce() -> T) -> T {
    f()
}

fn gather_head(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    g: &[f32],
    beta: &[f32],
    d: &DeltaRuleDims,
    h: usize,
) -> HeadInputs {
    let kh = h / (d.v_heads / d.k_heads);
    let mut hi = HeadInputs {
        q: Vec::with_capacity(d.len * d.k_dim),
        k: Vec::with_capacity(d.len * d.k_dim),
        v: Vec::with_capacity(d.len * d.v_dim),
        g: Vec::with_capacity(d.len),
        beta: Vec::with_capacity(d.len),
    };
    for t in 0..d.len {
        let kb = (t * d.k_heads + kh) * d.k_dim;
        hi.q.extend_from_slice(&q[kb..kb + d.k_dim]);
        hi.k.extend_from_slice(&k[kb..kb + d.k_dim]);
        let vb = (t * d.v_heads + h) * d.v_dim;
        hi.v.extend_from_slice(&v[vb..vb + d.v_dim]);
        hi.g.push(g[t * d.v_heads + h]);
        hi.beta.push(beta[t * d.v_heads + h]);
    }
    hi
}

/// Token recurrence for one head; `s` is updated in place, outputs [len, dv].
fn recurrent_head(hi: &HeadInputs, s: &mut [f32], dk: usize, dv: usize) -> Vec<f32> {
    let len = hi.g.len();
    let mut out = vec![0.0f32; len * dv];
    let mut delta = vec![0.0f32; dv];
    for t in 0..len {
        let kt = &hi.k[t * dk..(t + 1) * dk];
        let qt = &hi.q[t * dk..(t + 1) * dk];
        let decay = hi.g[t].exp();
        // Decay first, then read the prediction Sᵀk with the decayed state.
        s.iter_mut().for_each(|x| *x *= decay);
        delta.copy_from_slice(&hi.v[t * dv..(t + 1) * dv]);
        for (i, &ki) in kt.iter().enumerate() {
            let row = &s[i * dv..(i + 1) * dv];
            delta.iter_mut().zip(row).for_each(|(d, &r)| *d -= ki * r);
        }
        delta.iter_mut().for_each(|d| *d *= hi.beta[t]);
        let o = &mut out[t * dv..(t + 1) * dv];
        for i in 0..dk {
            let row = &mut s[i * dv..(i + 1) * dv];
            row.iter_mut()
                .zip(&delta)
                .for_each(|(r, &d)| *r += kt[i] * d);
            o.iter_mut()
                .zip(row.iter())
                .for_each(|(o, &r)| *o += qt[i] * r);
        }
    }
    out
}

/// Chunked form for one head (chunks of `chunk` tokens; the last may be shorter, which equals
/// transformers' zero padding since padded tokens have β = 0 and g = 0).
fn chunked_head(hi: &HeadInputs, s: &mut [f32], dk: usize, dv: usize, chunk: usize) -> Vec<f32> {
    let len = hi.g.len();
    let mut out = vec![0.0f32; len * dv];
    let mut start = 0;
    while start < len {
        let c = chunk.min(len - start);
        let qc = &hi.q[start * dk..(start + c) * dk];
        let kc = &hi.k[start * dk..(start + c) * dk];
        let vc = &hi.v[start * dv..(start + c) * dv];
        let beta = &hi.beta[start..start + c];
        // 1. G = inclusive cumulative log-decay inside the chunk, summed in f64: with strong decays
        //    G reaches −10³ within a chunk, and f32 differences G_i − G_j of such sums lose ~1e-4
        //    of relative accuracy in e^{G_i−G_j} (transformers' f32 cumsum shows exactly that).
        let gcum: Vec<f64> = hi.g[start..start + c]
            .iter()
            .scan(0.0f64, |acc, &g| {
                *acc += g as f64;
                Some(*acc)
            })
            .collect();
        let decay = |i: usize, j: usize| (gcum[i] - gcum[j]).exp() as f32;
        // 2. Gram matrices K Kᵀ and Q Kᵀ [c, c].
        let mut kk = vec![0.0f32; c * c];
        matmul_f32(&mut kk, kc, kc, c, dk, c, true, false, Par::Seq);
        let mut qk = vec![0.0f32; c * c];
        matmul_f32(&mut qk, qc, kc, c, dk, c, true, false, Par::Seq);
        // 3. T = (I + A)⁻¹ with A_ij = β_i (k_i·k_j) e^{G_i−G_j}, j < i, by forward substitution
        //    on the rows: T_i = e_i − Σ_{m<i} A_im T_m.
        let mut t_mat = vec![0.0f32; c * c];
        for i in 0..c {
            t_mat[i * c + i] = 1.0;
            for m in 0..i {
                let a_im = beta[i] * kk[i * c + m] * decay(i, m);
                if a_im != 0.0 {
                    let (done, row_i) = t_mat.split_at_mut(i * c);
                    let row_m = &done[m * c..m * c + m + 1];
                    row_i[..m + 1]
                        .iter_mut()
                        .zip(row_m)
                        .for_each(|(ti, &tm)| *ti -= a_im * tm);
                }
            }
        }
        // 4. U = T (β ⊙ V) ("new values"), W = T (β e^G ⊙ K).
        let mut bv = vec![0.0f32; c * dv];
        let mut bk = vec![0.0f32; c * dk];
        for i in 0..c {
            let eg = gcum[i].exp() as f32;
            bv[i * dv..(i + 1) * dv]
                .iter_mut()
                .zip(&vc[i * dv..(i + 1) * dv])
                .for_each(|(o, &x)| *o = beta[i] * x);
            bk[i * dk..(i + 1) * dk]
                .iter_mut()
                .zip(&kc[i * dk..(i + 1) * dk])
                .for_each(|(o, &x)| *o = beta[i] * eg * x);
        }
        let mut u = vec![0.0f32; c * dv];
        matmul_f32(&mut u, &t_mat, &bv, c, c, dv, false, false, Par::Seq);
        let mut w = vec![0.0f32; c * dk];
        matmul_f32(&mut w, &t_mat, &bk, c, c, dk, false, false, Par::Seq);
        // 5. V' = U − W S.
        let mut v_new = u;
        let mut ws = vec![0.0f32; c * dv];
        matmul_f32(&mut ws, &w, s, c, dk, dv, false, false, Par::Seq);
        v_new.iter_mut().zip(&ws).for_each(|(x, &y)| *x -= y);
        // 6. O = (Q ⊙ e^G) S + [(Q Kᵀ) ⊙ Γ] V', Γ_ij = e^{G_i−G_j} for j ≤ i.
        let mut q_decayed = qc.to_vec();
        for i in 0..c {
            let eg = gcum[i].exp() as f32;
            q_decayed[i * dk..(i + 1) * dk]
                .iter_mut()
                .for_each(|x| *x *= eg);
            for j in 0..c {
                qk[i * c + j] = if j <= i {
                    qk[i * c + j] * decay(i, j)
                } else {
                    0.0
                };
            }
        }
        let o = &mut out[start * dv..(start + c) * dv];
        matmul_f32(o, &q_decayed, s, c, dk, dv, false, false, Par::Seq);
        matmul_f32(o, &qk, &v_new, c, c, dv, false, true, Par::Seq);
        // 7. S ← e^{G_last} S + (K ⊙ e^{G_last−G})ᵀ V'.
        let decay_last = gcum[c - 1].exp() as f32;
        s.iter_mut().for_each(|x| *x *= decay_last);
        let mut k_scaled_t = vec![0.0f32; dk * c];
        for i in 0..c {
            let f = decay(c - 1, i);
            for j in 0..dk {
                k_scaled_t[j * c + i] = kc[i * dk + j] * f;
            }
        }
        matmul_f32(s, &k_scaled_t, &v_new, dk, c, dv, false, true, Par::Seq);
        start += c;
    }
    out
}

/// Runs the rule over all value heads. `chunk` = None selects the token recurrence.
/// Returns (o [len, v_heads, v_dim], final state [v_heads, k_dim, v_dim]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gated_delta_rule(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    g: &[f32],
    beta: &[f32],
    state: Option<&[f32]>,
    d: DeltaRuleDims,
    chunk: Option<usize>,
) -> (Vec<f32>, Vec<f32>) {
    let state_len = d.k_dim * d.v_dim;
    let results: Vec<(Vec<f32>, Vec<f32>)> = (0..d.v_heads)
        .into_par_iter()
        .map(|h| {
            let hi = gather_head(q, k, v, g, beta, &d, h);
            let mut s = match state {
                Some(st) => st[h * state_len..(h + 1) * state_len].to_vec(),
                None => vec![0.0f32; state_len],
            };
            let o = flushing_denormals(|| match chunk {
                Some(c) if c > 0 => chunked_head(&hi, &mut s, d.k_dim, d.v_dim, c),
                _ => recurrent_head(&hi, &mut s, d.k_dim, d.v_dim),
            });
            (o, s)
        })
        .collect();
    let mut out = vec![0.0f32; d.len * d.v_heads * d.v_dim];
    let mut new_state = Vec::with_capacity(d.v_heads * state_len);
    for (h, (o, s)) in results.into_iter().enumerate() {
        for t in 0..d.len {
            let dst = (t * d.v_heads + h) * d.v_dim;
            out[dst..dst + d.v_dim].copy_from_slice(&o[t * d.v_dim..(t + 1) * d.v_dim]);
        }
        new_state.extend_from_slice(&s);
    }
    (out, new_state)
}
