// B stored as f32: one word per element.
fn load_b(i: u32) -> f32 {
    return bitcast<f32>(b[i]);
}
