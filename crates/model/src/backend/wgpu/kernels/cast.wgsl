// dtype conversions on raw words. p = [n elements, mode]:
//   0 f32 → bf16 (round to nearest even, NaN kept quiet; one thread per output word of two values)
//   1 bf16 → f32   2 i64 → f32 (two's complement, low word first)
@group(0) @binding(0) var<storage, read> p: array<u32>;
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read_write> dst: array<u32>;

fn to_bf16(bits: u32) -> u32 {
    if ((bits & 0x7fffffffu) > 0x7f800000u) {
        return (bits >> 16u) | 0x40u;
    }
    return (bits + 0x7fffu + ((bits >> 16u) & 1u)) >> 16u;
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    let n = p[0];
    switch p[1] {
        case 0u: {
            if (2u * i < n) {
                let lo = to_bf16(src[2u * i]);
                let hi = select(0u, to_bf16(src[min(2u * i + 1u, n - 1u)]), 2u * i + 1u < n);
                dst[i] = lo | (hi << 16u);
            }
        }
        case 1u: {
            if (i < n) {
                let word = src[i >> 1u];
                dst[i] = select(word << 16u, word & 0xffff0000u, (i & 1u) == 1u);
            }
        }
        default: {
            if (i < n) {
                // |value| as two words, then its sign: exact for |value| < 2^24, rounded above.
                var lo = src[2u * i];
                var hi = src[2u * i + 1u];
                let negative = (hi & 0x80000000u) != 0u;
                if (negative) {
                    lo = ~lo + 1u;
                    hi = ~hi + select(0u, 1u, lo == 0u);
                }
                let magnitude = f32(hi) * 4294967296.0 + f32(lo);
                dst[i] = bitcast<u32>(select(magnitude, -magnitude, negative));
            }
        }
    }
}
