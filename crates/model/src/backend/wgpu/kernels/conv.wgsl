// Depthwise causal conv1d + SiLU over x [len, C] with weight [C, K] and the last K pre-conv inputs as
// state [K, C] (zeros when absent). ext = [state; x]; token t reads ext rows t+1 ..= t+K. One thread per
// output element; threads below K·C also write the new state (ext's last K rows).
// p = [len, channels, kernel, has state].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> state: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<storage, read_write> new_state: array<f32>;

fn ext(r: u32, c: u32) -> f32 {
    let channels = p[1];
    let kernel = p[2];
    if (r < kernel) {
        return select(0.0, state[r * channels + c], p[3] == 1u);
    }
    return x[(r - kernel) * channels + c];
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let len = p[0];
    let channels = p[1];
    let kernel = p[2];
    let c = i % channels;
    let t = i / channels;
    if (t < len) {
        var acc = 0.0;
        for (var j = 0u; j < kernel; j++) {
            acc += w[c * kernel + j] * ext(t + 1u + j, c);
        }
        y[i] = acc / (1.0 + exp(-acc));
    }
    if (t < kernel) {
        new_state[i] = ext(len + t, c);
    }
}
