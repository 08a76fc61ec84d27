// Rows ids[i] of a [rows, row_len] table (f32 or bf16 words) as f32 rows: an embedding lookup. A table
// larger than one binding is gathered window by window: this dispatch copies the ids that fall in rows
// [row_lo, row_hi), whose first element is element `base` of the bound window.
// p = [n ids, row_len, bf16, row_lo, row_hi, base].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> ids: array<u32>;
@group(0) @binding(2) var<storage, read> table: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let row_len = p[1];
    if (i >= p[0] * row_len) {
        return;
    }
    let id = ids[i / row_len];
    if (id < p[3] || id >= p[4]) {
        return;
    }
    let e = p[5] + (id - p[3]) * row_len + i % row_len;
    if (p[2] == 1u) {
        let word = table[e >> 1u];
        out[i] = bitcast<f32>(select(word << 16u, word & 0xffff0000u, (e & 1u) == 1u));
    } else {
        out[i] = bitcast<f32>(table[e]);
    }
}
