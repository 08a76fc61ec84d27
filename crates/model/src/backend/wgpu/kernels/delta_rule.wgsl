// The gated delta rule, token by token: S ← e^g S; δ = β (v − Sᵀk); S += k δᵀ; o = Sᵀq, per value
// head h (key head h / (Hv/Hk)), S ∈ R^{Dk×Dv}. Column j of S depends only on k, q and v_j, so each
// thread owns one column in registers and the workgroup only shares k_t and q_t: no reductions
// across threads. Workgroups: (ceil(Dv/64), Hv). p = [len, k_heads, v_heads, k_dim, v_dim, has state].
// Specialised: K_DIM (the column length).
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read> g: array<f32>;
@group(0) @binding(5) var<storage, read> beta: array<f32>;
@group(0) @binding(6) var<storage, read> state_in: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;
@group(0) @binding(8) var<storage, read_write> state_out: array<f32>;

var<workgroup> k_t: array<f32, K_DIM>;
var<workgroup> q_t: array<f32, K_DIM>;
var<workgroup> len_shared: u32;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let k_heads = p[1];
    let v_heads = p[2];
    let dv = p[4];
    let h = wg.y;
    let j = wg.x * 64u + tid;
    let kh = h / (v_heads / k_heads);
    let live = j < dv;
    var col: array<f32, K_DIM>;
    if (live && p[5] == 1u) {
        for (var i = 0u; i < K_DIM; i++) {
            col[i] = state_in[(h * K_DIM + i) * dv + j];
        }
    }
    if (tid == 0u) {
        len_shared = p[0];
    }
    let len = workgroupUniformLoad(&len_shared);
    for (var t = 0u; t < len; t++) {
        let kb = (t * k_heads + kh) * K_DIM;
        for (var i = tid; i < K_DIM; i += 64u) {
            k_t[i] = k[kb + i];
            q_t[i] = q[kb + i];
        }
        workgroupBarrier();
        if (live) {
            let decay = exp(g[t * v_heads + h]);
            var pred = 0.0;
            for (var i = 0u; i < K_DIM; i++) {
                col[i] *= decay;
                pred += k_t[i] * col[i];
            }
            let delta = beta[t * v_heads + h] * (v[(t * v_heads + h) * dv + j] - pred);
            var o = 0.0;
            for (var i = 0u; i < K_DIM; i++) {
                col[i] += k_t[i] * delta;
                o += q_t[i] * col[i];
            }
            out[(t * v_heads + h) * dv + j] = o;
        }
        workgroupBarrier();
    }
    if (live) {
        for (var i = 0u; i < K_DIM; i++) {
            state_out[(h * K_DIM + i) * dv + j] = col[i];
        }
    }
}
