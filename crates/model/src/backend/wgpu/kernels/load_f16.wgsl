// B stored as IEEE f16, two per word (element 2w in the low half), widened by its bit fields
// (unpack2x16float would need naga's SHADER_FLOAT16_IN_FLOAT32 capability on some backends).
fn load_b(i: u32) -> f32 {
    let h = (b[i >> 1u] >> (16u * (i & 1u))) & 0xffffu;
    let sign = (h & 0x8000u) << 16u;
    let exponent = (h >> 10u) & 0x1fu;
    let mantissa = h & 0x3ffu;
    if (exponent == 0u) {
        // Zero or subnormal: mantissa · 2^-24.
        let v = f32(mantissa) * 5.9604645e-8;
        return select(v, -v, sign != 0u);
    }
    if (exponent == 31u) {
        return bitcast<f32>(sign | 0x7f800000u | (mantissa << 13u));
    }
    return bitcast<f32>(sign | ((exponent + 112u) << 23u) | (mantissa << 13u));
}
