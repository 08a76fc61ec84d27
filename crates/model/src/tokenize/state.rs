//! The state text of the A1.5 prompt: 256 bins of the normalized, padded state.
//!
//! Official code (`InternVLAA15ChatProcessorTransformFn._encode_state`): pad the normalized float32
//! state with zeros to `max_state_dim` = 32 (a longer state is kept whole), `u = s / 3` in float32,
//! `bins = digitize(u, linspace(-1, 1, 257)[:-1]) - 1`, then `"State: " + " ".join(bins)`.
//! `digitize` compares the float32 `u` with float64 edges, i.e. exactly; so does this port:
//! `bin = #{edges e_i = -1 + i/128 : e_i <= u} - 1`, which is -1 for u < -1, `floor((u+1)*128)`
//! inside, and 255 for u >= 1 - 1/128. A closed form in floats would misbin values such as
//! u = -1e-30 (bin 127, not 128). NaN and ±inf are refused (the official code would print 255 or -1).

use super::error::{Result, TokenizeError};

/// `max_state_dim` of the A1.5 config.
pub const MAX_STATE_DIM: usize = 32;

/// Number of left bin edges (`linspace(-1, 1, 257)[:-1]`).
pub const NUM_EDGES: usize = 256;

/// Left edge `i` of the state bins, `-1 + i/128` (exact in f64, as `np.linspace` computes it).
pub fn bin_edge(i: usize) -> f64 {
    -1.0 + i as f64 * (2.0 / NUM_EDGES as f64)
}

/// Bin of one already divided value `u`: the number of edges `<= u`, minus one.
pub fn digitize(u: f32) -> i32 {
    let u = f64::from(u);
    // Edges are increasing: binary search for the count of edges <= u.
    let (mut lo, mut hi) = (0usize, NUM_EDGES);
    while lo < hi {
        let mid = (lo + hi) / 2;
        if bin_edge(mid) <= u {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo as i32 - 1
}

/// The bins of a normalized state (zero-padded to `max_state_dim`, never truncated).
pub fn state_bins(state: &[f32], max_state_dim: usize) -> Result<Vec<i32>> {
    if let Some((index, value)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(TokenizeError::NonFinite {
            what: "state",
            index,
            value: f64::from(*value),
        });
    }
    let len = state.len().max(max_state_dim);
    Ok((0..len)
        .map(|i| digitize(state.get(i).copied().unwrap_or(0.0) / 3.0))
        .collect())
}

/// The bins as decimal text joined by single spaces (`" ".join(map(str, bins))`).
pub fn format_state(bins: &[i32]) -> String {
    let mut out = String::with_capacity(bins.len() * 4);
    for (i, b) in bins.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        out.push_str(&b.to_string());
    }
    out
}

/// `"State: " + format_state(state_bins(state))`, the piece of the user text.
pub fn state_text(state: &[f32], max_state_dim: usize) -> Result<String> {
    Ok(format!(
        "State: {}",
        format_state(&state_bins(state, max_state_dim)?)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digitize_table_of_the_spec() {
        // fast_state_flow.md §2.4, values given directly as u.
        for (u, bin) in [
            (-1.5f32, -1),
            (-1.0, 0),
            (-1e-30, 127),
            (0.0, 128),
            (0.5, 192),
            (0.99, 254),
            (0.9921875, 255),
            (1.5, 255),
            (f32::from_bits(0xBF80_0001), -1), // just below -1
        ] {
            assert_eq!(digitize(u), bin, "u = {u}");
        }
    }

    #[test]
    fn every_edge_opens_its_bin() {
        for i in 0..NUM_EDGES {
            let edge = bin_edge(i) as f32;
            assert_eq!(digitize(edge), i as i32);
            let below = if edge == 0.0 {
                -f32::from_bits(1)
            } else if edge > 0.0 {
                f32::from_bits(edge.to_bits() - 1)
            } else {
                f32::from_bits(edge.to_bits() + 1)
            };
            assert_eq!(digitize(below), i as i32 - 1, "just below edge {i}");
        }
    }

    #[test]
    fn pads_with_128_and_keeps_long_states() {
        let bins = state_bins(&[0.0, 3.0, -3.0, -3.5, 0.3], MAX_STATE_DIM).unwrap();
        assert_eq!(bins.len(), 32);
        assert_eq!(&bins[..5], &[128, 255, 0, -1, 140]);
        assert!(bins[5..].iter().all(|b| *b == 128));
        assert_eq!(state_bins(&[0.0; 40], MAX_STATE_DIM).unwrap().len(), 40);
        assert_eq!(format_state(&[128, -1, 7]), "128 -1 7");
    }

    #[test]
    fn non_finite_state_is_refused() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let err = state_bins(&[0.1, bad], MAX_STATE_DIM).unwrap_err();
            assert!(
                matches!(
                    err,
                    TokenizeError::NonFinite {
                        what: "state",
                        index: 1,
                        ..
                    }
                ),
                "{err}"
            );
        }
    }
}
