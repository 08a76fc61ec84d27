// A as f32 scalars (any K): reads past the row end give 0, so they add nothing.
@group(0) @binding(1) var<storage, read> a: array<f32>;

fn a_row4(base: u32, kk: u32, k: u32) -> vec4<f32> {
    return vec4<f32>(
        select(0.0, a[base + kk], kk < k),
        select(0.0, a[base + kk + 1u], kk + 1u < k),
        select(0.0, a[base + kk + 2u], kk + 2u < k),
        select(0.0, a[base + kk + 3u], kk + 3u < k));
}
