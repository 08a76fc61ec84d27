// Elementwise unary ops on f32: y = f(x). p = [n, op, mul bits, add bits].
// Ops as backend::UnaryOp: 0 silu, 1 sigmoid, 2 exp, 3 neg, 4 gelu tanh, 5 gelu erf, 6 softplus, 7 affine.
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// erf by Abramowitz & Stegun 7.1.26 (|error| ≤ 1.5e-7): WGSL has no erf builtin.
fn erf_approx(v: f32) -> f32 {
    let s = sign(v);
    let a = abs(v);
    let t = 1.0 / (1.0 + 0.3275911 * a);
    let poly = ((((1.061405429 * t - 1.453152027) * t + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t;
    return s * (1.0 - poly * exp(-a * a));
}

// tanh as 1 − 2/(e^{2v}+1): saturates to ±1 instead of overflowing to NaN on some drivers.
fn tanh_stable(v: f32) -> f32 {
    return 1.0 - 2.0 / (exp(2.0 * v) + 1.0);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= p[0]) {
        return;
    }
    let v = x[i];
    var r: f32;
    switch p[1] {
        case 0u: { r = v / (1.0 + exp(-v)); }
        case 1u: { r = 1.0 / (1.0 + exp(-v)); }
        case 2u: { r = exp(v); }
        case 3u: { r = -v; }
        case 4u: { r = 0.5 * v * (1.0 + tanh_stable(0.7978846 * (v + 0.044715 * v * v * v))); }
        case 5u: { r = 0.5 * v * (1.0 + erf_approx(v * 0.70710678)); }
        // torch's threshold 20; below −15, log(1+e^v) rounds to 0 in f32 while e^v is the answer.
        case 6u: { r = select(select(log(1.0 + exp(v)), exp(v), v < -15.0), v, v > 20.0); }
        default: { r = v * bitcast<f32>(p[2]) + bitcast<f32>(p[3]); }
    }
    y[i] = r;
}
