//! Depthwise causal conv1d + SiLU, the Gated DeltaNet short convolution. The state holds the last
//! `kernel` *pre-conv* inputs (oldest first), as transformers' conv cache does.

use super::fastmath::{self, silu};
use rayon::prelude::*;

/// x [len, channels], weight [channels, kernel], state [kernel, channels] (zeros when absent).
/// Returns (silu(conv) [len, channels], new state [kernel, channels]).
pub(crate) fn causal_conv1d_silu(
    x: &[f32],
    weight: &[f32],
    state: Option<&[f32]>,
    len: usize,
    channels: usize,
    kernel: usize,
) -> (Vec<f32>, Vec<f32>) {
    // ext = [state; x]: token t's window is ext rows t+1 ..= t+kernel (tap kernel-1 is token t).
    let mut ext = Vec::with_capacity((kernel + len) * channels);
    match state {
        Some(s) => ext.extend_from_slice(s),
        None => ext.resize(kernel * channels, 0.0),
    }
    ext.extend_from_slice(x);
    // Taps as [kernel, channels] rows, so each tap is one contiguous multiply-add over the
    // channels of a token (vectorised), summed in tap order 0..kernel as a per-channel loop would.
    let mut taps = vec![0.0f32; kernel * channels];
    for c in 0..channels {
        for j in 0..kernel {
            taps[j * channels + c] = weight[c * kernel + j];
        }
    }
    let mut out = vec![0.0f32; len * channels];
    let row = |(t, o): (usize, &mut [f32])| {
        fastmath::dispatch(
            #[inline(always)]
            || {
                o.fill(0.0);
                for j in 0..kernel {
                    let w = &taps[j * channels..(j + 1) * channels];
                    let x = &ext[(t + 1 + j) * channels..(t + 2 + j) * channels];
                    o.iter_mut()
                        .zip(w.iter().zip(x))
                        .for_each(|(o, (&w, &x))| *o += w * x);
                }
                o.iter_mut().for_each(|v| *v = silu(*v));
            },
        )
    };
    if len * channels * kernel >= 1 << 16 {
        out.par_chunks_mut(channels).enumerate().for_each(row);
    } else {
        out.chunks_mut(channels).enumerate().for_each(row);
    }
    let new_state = ext[len * channels..(len + kernel) * channels].to_vec();
    (out, new_state)
}
