// A as vec4 (K a multiple of 4, so every row starts on a vector): one 16-byte load per step.
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;

fn a_row4(base: u32, kk: u32, k: u32) -> vec4<f32> {
    return a[(base + kk) >> 2u];
}
