// Row normalisations over the last dim, one workgroup per row, statistics reduced in workgroup memory.
// p = [rows, row_len, op (0 rms, 1 layer, 2 l2, 3 gated rms), eps bits, has weight, has bias].
// Gated RMS: rms_norm(x)·w·silu(gate). Absent weight/bias/gate are bound to a dummy buffer.
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read> gate: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

var<workgroup> partial: array<f32, 256>;

// The sum of every thread's `v` (all threads call it: it has barriers).
fn workgroup_sum(tid: u32, v: f32) -> f32 {
    partial[tid] = v;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride = stride >> 1u) {
        if (tid < stride) {
            partial[tid] = partial[tid] + partial[tid + stride];
        }
        workgroupBarrier();
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) tid: u32) {
    let row = wg.x + wg.y * nwg.x;
    let n = p[1];
    let op = p[2];
    let eps = bitcast<f32>(p[3]);
    // Rows past the end still take part in the barriers; they read row 0 and write nothing.
    let live = row < p[0];
    let base = select(0u, row * n, live);
    // Two reductions for every op (barriers must be in uniform control flow, and op is a
    // parameter): the mean (LayerNorm only; 0 otherwise), then Σ(x − mean)², which is Σx² for the
    // others. inv = rsqrt(that/n + eps), or rsqrt(Σx² + eps) for L2.
    var s = 0.0;
    for (var i = tid; i < n; i += 256u) {
        s += x[base + i];
    }
    let total = workgroup_sum(tid, s);
    let mean = select(0.0, total / f32(n), op == 1u);
    var v = 0.0;
    for (var i = tid; i < n; i += 256u) {
        let d = x[base + i] - mean;
        v += d * d;
    }
    let squares = workgroup_sum(tid, v);
    let inv = select(inverseSqrt(squares / f32(n) + eps), inverseSqrt(squares + eps), op == 2u);
    if (!live) {
        return;
    }
    for (var i = tid; i < n; i += 256u) {
        var o = (x[base + i] - mean) * inv;
        if (p[4] == 1u) {
            o *= w[i];
        }
        if (p[5] == 1u) {
            o += b[i];
        }
        if (op == 3u) {
            let g = gate[base + i];
            o *= g / (1.0 + exp(-g));
        }
        y[base + i] = o;
    }
}
