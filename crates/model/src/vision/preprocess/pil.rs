//! Pillow's 8-bit bicubic resize (`Image.resize(size, Image.BICUBIC)`, `libImaging/Resample.c`),
//! which the plain (PIL) Qwen image processor uses on uint8 input.
//!
//! Two separable passes, each skipped when that side keeps its size. The horizontal pass goes first,
//! except when the height shrinks by more than twice as many pixels as the width does
//! (`h − h' > 2·(w − w')` with `h' < h`), where Pillow ≥ 12 resizes vertically first (Pillow
//! PR #9549; the rule was fitted exactly on 3 700 random size pairs against Pillow 13.0.0). Per output index the
//! coefficients are computed in f64 (`precompute_coeffs`: support 2·max(scale, 1), Keys cubic
//! a = −0.5 in PIL's own form), normalised, then quantised to i32 with 22 fractional bits
//! (`normalize_coeffs_8bpc`). A pixel is `clip8(2²¹ + Σ pixel·k)`, i.e. the rounded, clamped
//! fixed-point sum. The output is 8-bit, so rounding happens after each pass.

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's `bicubic_filter` (a = −0.5).
fn bicubic_filter(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// Fixed-point coefficients of one axis.
struct Coeffs {
    start: Vec<usize>,
    len: Vec<usize>,
    k: Vec<i32>,
    stride: usize,
}

/// `precompute_coeffs` (box = the whole input) followed by `normalize_coeffs_8bpc`.
fn coeffs(in_size: usize, out_size: usize) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let stride = support.ceil() as usize * 2 + 1;
    let mut c = Coeffs {
        start: Vec::new(),
        len: Vec::new(),
        k: vec![0; out_size * stride],
        stride,
    };
    let mut kk = vec![0f64; stride];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64);
        let len = (xmax - xmin).max(0) as usize;
        let mut ww = 0.0;
        for (x, k) in kk.iter_mut().enumerate().take(len) {
            let w = bicubic_filter((x as f64 + xmin as f64 - center + 0.5) * ss);
            *k = w;
            ww += w;
        }
        for (x, k) in kk.iter_mut().enumerate() {
            let v = if x < len && ww != 0.0 {
                *k / ww
            } else if x < len {
                *k
            } else {
                0.0
            };
            let q = v * (1u32 << PRECISION_BITS) as f64;
            c.k[xx * stride + x] = if v < 0.0 {
                (-0.5 + q) as i32
            } else {
                (0.5 + q) as i32
            };
        }
        c.start.push(xmin as usize);
        c.len.push(len);
    }
    c
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resamples each row of an interleaved `rows × in_w × channels` image to `out_w` pixels.
fn horizontal(src: &[u8], channels: usize, rows: usize, in_w: usize, out_w: usize) -> Vec<u8> {
    let c = coeffs(in_w, out_w);
    let mut out = vec![0u8; rows * out_w * channels];
    for y in 0..rows {
        let line = &src[y * in_w * channels..(y + 1) * in_w * channels];
        for x in 0..out_w {
            let k = &c.k[x * c.stride..x * c.stride + c.len[x]];
            for ch in 0..channels {
                let mut acc: i64 = 1 << (PRECISION_BITS - 1);
                for (j, &kj) in k.iter().enumerate() {
                    acc += line[(c.start[x] + j) * channels + ch] as i64 * kj as i64;
                }
                out[(y * out_w + x) * channels + ch] = clip8(acc);
            }
        }
    }
    out
}

/// Resamples each column of an interleaved `in_h × width × channels` image to `out_h` pixels.
fn vertical(src: &[u8], channels: usize, in_h: usize, width: usize, out_h: usize) -> Vec<u8> {
    let c = coeffs(in_h, out_h);
    let row = width * channels;
    let mut out = vec![0u8; out_h * row];
    for y in 0..out_h {
        let k = &c.k[y * c.stride..y * c.stride + c.len[y]];
        for i in 0..row {
            let mut acc: i64 = 1 << (PRECISION_BITS - 1);
            for (j, &kj) in k.iter().enumerate() {
                acc += src[(c.start[y] + j) * row + i] as i64 * kj as i64;
            }
            out[y * row + i] = clip8(acc);
        }
    }
    out
}

/// Bicubic resize of an interleaved 8-bit image with `channels` channels, bit-exact with
/// Pillow 13's `Image.resize(..., Image.BICUBIC)`. All sizes must be at least 1.
pub fn bicubic_u8(
    src: &[u8],
    channels: usize,
    in_h: usize,
    in_w: usize,
    out_h: usize,
    out_w: usize,
) -> Vec<u8> {
    debug_assert_eq!(src.len(), channels * in_h * in_w);
    let (need_h, need_v) = (out_w != in_w, out_h != in_h);
    let vertical_first = out_h < in_h && (in_h - out_h) as i64 > 2 * (in_w as i64 - out_w as i64);
    match (need_h, need_v) {
        (false, false) => src.to_vec(),
        (true, false) => horizontal(src, channels, in_h, in_w, out_w),
        (false, true) => vertical(src, channels, in_h, in_w, out_h),
        (true, true) if vertical_first => horizontal(
            &vertical(src, channels, in_h, in_w, out_h),
            channels,
            out_h,
            in_w,
            out_w,
        ),
        (true, true) => vertical(
            &horizontal(src, channels, in_h, in_w, out_w),
            channels,
            in_h,
            out_w,
            out_h,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_is_kept() {
        let src = vec![200u8; 3 * 5 * 7];
        assert!(bicubic_u8(&src, 3, 5, 7, 32, 64).iter().all(|&v| v == 200));
        assert_eq!(bicubic_u8(&src, 3, 5, 7, 5, 7), src);
    }

    #[test]
    fn overshoot_is_clamped() {
        // A hard edge rings under the cubic kernel; the 8-bit output clamps at 0 and 255.
        let src: Vec<u8> = (0..16).map(|x| if x < 8 { 0 } else { 255 }).collect();
        let out = bicubic_u8(&src, 1, 1, 16, 1, 64);
        assert_eq!(out[0], 0);
        assert_eq!(out[63], 255);
    }
}
