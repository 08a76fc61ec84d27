// Copies `len` words of each of `rows` rows: dst[r·dst_stride + dst_off + x] = src[r·src_stride +
// src_off + x]. Narrow (a column slice) and concatenation along the last dim (one part into its
// columns) are both this copy. Works on raw 32-bit words (f32; i64 as two words).
// p = [rows, len, src_stride, src_off, dst_stride, dst_off].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let len = p[1];
    if (i >= p[0] * len) {
        return;
    }
    let r = i / len;
    let x = i % len;
    dst[r * p[4] + p[5] + x] = src[r * p[2] + p[3] + x];
}
