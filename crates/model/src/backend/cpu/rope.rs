//! Rotary position embedding on the first `rotary_dim` dims of each head, NeoX pairing
//! (dim i with i + rotary_dim/2): x' = x·cos + rotate_half(x)·sin.

pub(crate) fn rope(
    x: &[f32],
    cos: &[f32],
    sin: &[f32],
    tokens: usize,
    heads: usize,
    head_dim: usize,
    rotary_dim: usize,
) -> Vec<f32> {
    let mut out = x.to_vec();
    let half = rotary_dim / 2;
    for t in 0..tokens {
        let c = &cos[t * rotary_dim..(t + 1) * rotary_dim];
        let s = &sin[t * rotary_dim..(t + 1) * rotary_dim];
        for h in 0..heads {
            let base = (t * heads + h) * head_dim;
            let xin = &x[base..base + rotary_dim];
            let o = &mut out[base..base + rotary_dim];
            for i in 0..half {
                o[i] = xin[i] * c[i] - xin[i + half] * s[i];
                o[i + half] = xin[i + half] * c[i + half] + xin[i] * s[i + half];
            }
        }
    }
    out
}
