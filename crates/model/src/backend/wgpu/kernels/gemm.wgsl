// C[b] = A[b] · op(B[b]) (+ bias), register-blocked: each thread computes a 4×4 block of C, a
// 16×16 workgroup a 64×64 tile; k advances 4 at a time with the four A values of a row read as one
// vec4 and B's four columns widened from its stored form (load_b: f32, bf16 or f16 words, unpacked
// here). No workgroup-memory tiling: on lavapipe it does not pay (spec/rust_deps.md §1).
// B may be a window of a larger weight: columns [n_offset, n_offset + n_count) of C, B elements from
// b_base within the bound window. p = [m, n_total, k, a_batch_stride, b_batch_stride, transposed,
// has bias, n_offset, n_count, b_base].
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(2) var<storage, read> b: array<u32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

// From the snippets appended to this file: the binding of A (1) with a_row4(base, kk, k), the
// four A values of a row at kk.. as a vec4 (one vector load where K is a multiple of 4), and
// load_b(i), element i of B as f32.

fn b_at(idx: u32, valid: bool) -> f32 {
    return select(0.0, load_b(idx), valid);
}

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let m = p[0];
    let n_total = p[1];
    let k = p[2];
    let transposed = p[5] == 1u;
    let n_offset = p[7];
    let n_count = p[8];
    let b_base = p[9] + gid.z * p[4];
    let row0 = gid.y * 4u;
    let col0 = gid.x * 4u;
    if (row0 >= m || col0 >= n_count) {
        return;
    }
    // Rows and columns past the edge are clamped for reading and skipped for writing.
    var a_base: array<u32, 4>;
    var cols: array<u32, 4>;
    for (var r = 0u; r < 4u; r++) {
        a_base[r] = gid.z * p[3] + min(row0 + r, m - 1u) * k;
        cols[r] = min(col0 + r, n_count - 1u);
    }
    var acc: array<vec4<f32>, 4>;
    for (var kk = 0u; kk < k; kk += 4u) {
        // bt[c] = B[kk..kk+4, col c] as a vec4 along k.
        var bt: array<vec4<f32>, 4>;
        for (var cc = 0u; cc < 4u; cc++) {
            let col = cols[cc];
            if (transposed) {
                let base = b_base + col * k + kk;
                bt[cc] = vec4<f32>(b_at(base, true), b_at(base + 1u, kk + 1u < k),
                                   b_at(base + 2u, kk + 2u < k), b_at(base + 3u, kk + 3u < k));
            } else {
                let base = b_base + kk * n_total + col;
                bt[cc] = vec4<f32>(b_at(base, true), b_at(base + n_total, kk + 1u < k),
                                   b_at(base + 2u * n_total, kk + 2u < k),
                                   b_at(base + 3u * n_total, kk + 3u < k));
            }
        }
        for (var r = 0u; r < 4u; r++) {
            let av = a_row4(a_base[r], kk, k);
            acc[r] += vec4<f32>(dot(av, bt[0]), dot(av, bt[1]), dot(av, bt[2]), dot(av, bt[3]));
        }
    }
    for (var r = 0u; r < 4u; r++) {
        let row = row0 + r;
        if (row < m) {
            for (var cc = 0u; cc < 4u; cc++) {
                let col = col0 + cc;
                if (col < n_count) {
                    var val = acc[r][cc];
                    if (p[6] == 1u) {
                        val += bias[n_offset + col];
                    }
                    c[(gid.z * m + row) * n_total + n_offset + col] = val;
                }
            }
        }
    }
}
