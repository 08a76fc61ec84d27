// Rotary embedding on the first rotary_dim dims of each head, NeoX pairing (i ↔ i + rotary_dim/2),
// per-token tables cos, sin [tokens, rotary_dim] (partial, mRoPE and 2-D vision rotary all reach the
// kernel as such tables). p = [tokens, heads, head_dim, rotary_dim].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> cos_t: array<f32>;
@group(0) @binding(3) var<storage, read> sin_t: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let heads = p[1];
    let head_dim = p[2];
    let rd = p[3];
    if (i >= p[0] * heads * head_dim) {
        return;
    }
    let d = i % head_dim;
    let t = i / (heads * head_dim);
    if (d >= rd) {
        y[i] = x[i];
        return;
    }
    let half_rd = rd / 2u;
    let c = cos_t[t * rd + d];
    let s = sin_t[t * rd + d];
    if (d < half_rd) {
        y[i] = x[i] * c - x[i + half_rd] * s;
    } else {
        y[i] = x[i] * c + x[i - half_rd] * s;
    }
}
