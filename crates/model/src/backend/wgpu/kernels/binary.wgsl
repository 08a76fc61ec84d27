// y = a ∘ b with b repeating over a (a's length is a multiple of b's). p = [n, b_len, op (0 add, 1 mul)].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= p[0]) {
        return;
    }
    let bv = b[i % p[1]];
    y[i] = select(a[i] + bv, a[i] * bv, p[2] == 1u);
}
