// General permutation copy on 32-bit words: output element i (row-major over out_dims) reads the
// source at Σ idx_a · src_stride_a. p = [n, rank, out_dims[8], src_strides[8]].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= p[0]) {
        return;
    }
    let rank = p[1];
    var rest = i;
    var off = 0u;
    for (var a = 0u; a < rank; a++) {
        let axis = rank - 1u - a;
        let dim = p[2u + axis];
        off += (rest % dim) * p[10u + axis];
        rest = rest / dim;
    }
    dst[i] = src[off];
}
