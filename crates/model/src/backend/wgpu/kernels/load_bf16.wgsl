// B stored as bf16, two per word (element 2w in the low half): bf16 is the top half of an f32.
fn load_b(i: u32) -> f32 {
    let word = b[i >> 1u];
    return bitcast<f32>(select(word << 16u, word & 0xffff0000u, (i & 1u) == 1u));
}
