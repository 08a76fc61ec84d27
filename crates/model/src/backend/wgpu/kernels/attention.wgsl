// softmax(q kᵀ·scale + mask) v, one workgroup per (query, head), keys in blocks of 64 with an online
// softmax (running max and sum, flash-attention style), so no [lq, lk] score matrix is stored.
// Query head h reads kv head h / (heads / kv_heads) (GQA). Each query i sees keys ranges[2i] ..
// ranges[2i+1] (none / causal / segment masks, resolved on the host), and, with an explicit mask,
// only those with mask[i, j] ≠ 0. A query that sees no key gets zeros.
// p = [lq, lk, heads, kv_heads, head_dim, v_dim, scale bits, has mask].
// Specialised: HEAD_DIM_MAX (workgroup copy of q), V_PER_THREAD = ceil(v_dim / 64).
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read> ranges: array<u32>;
@group(0) @binding(5) var<storage, read> mask: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;

const BLOCK: u32 = 64u;
// Finite stand-in for −∞: exp(NEG_BIG − NEG_BIG) stays 1, never NaN.
const NEG_BIG: f32 = -3.0e38;

var<workgroup> q_row: array<f32, HEAD_DIM_MAX>;
var<workgroup> block: array<f32, BLOCK>;
var<workgroup> key_lo: u32;
var<workgroup> key_hi: u32;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let i = wg.x;
    let h = wg.y;
    let lk = p[1];
    let heads = p[2];
    let kv_heads = p[3];
    let d = p[4];
    let dv = p[5];
    let scale = bitcast<f32>(p[6]);
    let has_mask = p[7] == 1u;
    let kvh = h / (heads / kv_heads);
    for (var x = tid; x < d; x += BLOCK) {
        q_row[x] = q[(i * heads + h) * d + x] * scale;
    }
    if (tid == 0u) {
        key_lo = ranges[2u * i];
        key_hi = ranges[2u * i + 1u];
    }
    // The key range drives the loop (with barriers inside): it must be uniform.
    let lo = workgroupUniformLoad(&key_lo);
    let hi = workgroupUniformLoad(&key_hi);
    var running_max = NEG_BIG;
    var running_sum = 0.0;
    var acc: array<f32, V_PER_THREAD>;
    for (var j0 = lo; j0 < hi; j0 += BLOCK) {
        let j = j0 + tid;
        var live = j < hi;
        if (live && has_mask) {
            live = mask[i * lk + j] != 0.0;
        }
        var s = NEG_BIG;
        if (live) {
            s = 0.0;
            let kb = (j * kv_heads + kvh) * d;
            for (var x = 0u; x < d; x++) {
                s += q_row[x] * k[kb + x];
            }
        }
        block[tid] = s;
        workgroupBarrier();
        var block_max = running_max;
        for (var t = 0u; t < BLOCK; t++) {
            block_max = max(block_max, block[t]);
        }
        workgroupBarrier();
        let correction = exp(running_max - block_max);
        block[tid] = select(0.0, exp(s - block_max), live);
        workgroupBarrier();
        var block_sum = 0.0;
        for (var t = 0u; t < BLOCK; t++) {
            block_sum += block[t];
        }
        running_sum = running_sum * correction + block_sum;
        let n = min(BLOCK, hi - j0);
        for (var r = 0u; r < V_PER_THREAD; r++) {
            let x = tid + r * BLOCK;
            if (x < dv) {
                var a = acc[r] * correction;
                for (var t = 0u; t < n; t++) {
                    a += block[t] * v[((j0 + t) * kv_heads + kvh) * dv + x];
                }
                acc[r] = a;
            }
        }
        running_max = block_max;
        workgroupBarrier();
    }
    for (var r = 0u; r < V_PER_THREAD; r++) {
        let x = tid + r * BLOCK;
        if (x < dv) {
            out[(i * heads + h) * dv + x] = select(0.0, acc[r] / running_sum, running_sum > 0.0);
        }
    }
}
