//! Multi-head attention with grouped K/V heads on token-major tensors, one rayon task per query
//! head; scores and the weighted sum go through faer on strided views (no gathers).

use super::fastmath;
use super::gemm::matmul_f32_strided;
use super::norm::softmax_in_place;
use crate::backend::AttentionDims;
use faer::Par;
use rayon::prelude::*;

/// Which keys a query row sees, resolved to CPU data.
pub(crate) enum CpuMask<'a> {
    None,
    Causal {
        offset: usize,
    },
    /// [lq, lk], 1 visible, 0 hidden.
    Visible(&'a [f32]),
}

/// out [lq, heads, v_dim] = softmax(q kᵀ·scale + mask) v, with query head h reading kv head
/// h / (heads / kv_heads).
pub(crate) fn attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    d: AttentionDims,
    mask: &CpuMask<'_>,
) -> Vec<f32> {
    let group = d.heads / d.kv_heads;
    let per_head: Vec<Vec<f32>> = (0..d.heads)
        .into_par_iter()
        .map(|h| {
            let kvh = h / group;
            let mut scores = vec![0.0f32; d.lq * d.lk];
            // scores = q_h · k_hᵀ, both strided token-major views.
            matmul_f32_strided(
                &mut scores,
                d.lk,
                &q[h * d.head_dim..],
                d.heads * d.head_dim,
                &k[kvh * d.head_dim..],
                d.kv_heads * d.head_dim,
                d.lq,
                d.head_dim,
                d.lk,
                true,
                false,
                Par::Seq,
            );
            for (i, row) in scores.chunks_mut(d.lk).enumerate() {
                // Causal rows: keys past the limit get no weight; the rest is a plain softmax.
                let limit = match mask {
                    CpuMask::Causal { offset } => (offset + i + 1).min(d.lk),
                    _ => d.lk,
                };
                let (live, hidden) = row.split_at_mut(limit);
                fastmath::dispatch(
                    #[inline(always)]
                    || match mask {
                        CpuMask::Visible(m) => live
                            .iter_mut()
                            .zip(&m[i * d.lk..i * d.lk + limit])
                            .for_each(|(s, &vis)| {
                                *s = if vis != 0.0 {
                                    *s * d.scale
                                } else {
                                    f32::NEG_INFINITY
                                }
                            }),
                        _ => live.iter_mut().for_each(|s| *s *= d.scale),
                    },
                );
                softmax_in_place(live);
                hidden.fill(0.0);
            }
            let mut out = vec![0.0f32; d.lq * d.v_dim];
            matmul_f32_strided(
                &mut out,
                d.v_dim,
                &scores,
                d.lk,
                &v[kvh * d.v_dim..],
                d.kv_heads * d.v_dim,
                d.lq,
                d.lk,
                d.v_dim,
                false,
                false,
                Par::Seq,
            );
            out
        })
        .collect();
    let mut out = vec![0.0f32; d.lq * d.heads * d.v_dim];
    for (h, o) in per_head.iter().enumerate() {
        for i in 0..d.lq {
            let dst = (i * d.heads + h) * d.v_dim;
            out[dst..dst + d.v_dim].copy_from_slice(&o[i * d.v_dim..(i + 1) * d.v_dim]);
        }
    }
    out
}

/// Block-diagonal bidirectional attention (one segment per image): each segment of consecutive
/// tokens attends only within itself.
pub(crate) fn segment_attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    d: AttentionDims,
    segments: &[usize],
) -> Vec<f32> {
    let mut out = Vec::with_capacity(d.lq * d.heads * d.v_dim);
    let mut start = 0;
    for &len in segments {
        let seg = AttentionDims {
            lq: len,
            lk: len,
            ..d
        };
        let qs = &q[start * d.heads * d.head_dim..(start + len) * d.heads * d.head_dim];
        let ks = &k[start * d.kv_heads * d.head_dim..(start + len) * d.kv_heads * d.head_dim];
        let vs = &v[start * d.kv_heads * d.v_dim..(start + len) * d.kv_heads * d.v_dim];
        out.extend(attention(qs, ks, vs, seg, &CpuMask::None));
        start += len;
    }
    out
}
