// out[rows[i]] = src[i] for rows of row_len (out already holds a copy of the target).
// p = [n rows, row_len].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> rows: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let row_len = p[1];
    if (i >= p[0] * row_len) {
        return;
    }
    out[rows[i / row_len] * row_len + i % row_len] = src[i];
}
