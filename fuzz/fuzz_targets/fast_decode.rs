//! FAST decode on arbitrary token lists and shapes, in all three modes: it must never panic,
//! official and relaxed decoding must always return a (T, D) chunk, and strict decoding may only
//! fail with a typed error.
#![no_main]

use std::sync::OnceLock;

use internvla_model::tokenize::fast::{DecodeMode, FastTokenizer};
use libfuzzer_sys::fuzz_target;

fn tokenizer() -> &'static FastTokenizer {
    static FAST: OnceLock<FastTokenizer> = OnceLock::new();
    FAST.get_or_init(|| {
        FastTokenizer::from_dir(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/tokenize/fast_tiny"
        ))
        .expect("fixture tokenizer")
    })
}

fuzz_target!(|data: &[u8]| {
    let fast = tokenizer();
    let Some((&head, rest)) = data.split_first() else {
        return;
    };
    let horizon = usize::from(head % 64) + 1;
    let dim = usize::from(rest.first().copied().unwrap_or(7) % 40) + 1;
    let body = rest.get(1..).unwrap_or(&[]);
    // Ids from little-endian u16 pairs: mostly inside the vocabulary, some just past it.
    let vocab = fast.vocab_size() as u32;
    let ids: Vec<u32> = body
        .chunks_exact(2)
        .map(|c| u32::from(u16::from_le_bytes([c[0], c[1]])) % (vocab + 64))
        .collect();
    for mode in [
        DecodeMode::Official,
        DecodeMode::Relaxed,
        DecodeMode::Strict,
    ] {
        match fast.decode(&ids, horizon, dim, mode) {
            Ok(decoded) => assert_eq!(decoded.actions.len(), horizon * dim),
            Err(err) => assert_eq!(mode, DecodeMode::Strict, "{mode:?} failed: {err}"),
        }
    }
    // Signed ids as JSON would carry them, including negatives.
    let signed: Vec<i64> = body
        .chunks_exact(4)
        .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        .collect();
    for mode in [
        DecodeMode::Official,
        DecodeMode::Relaxed,
        DecodeMode::Strict,
    ] {
        if let Ok(decoded) = fast.decode_signed(&signed, horizon, dim, mode) {
            assert_eq!(decoded.actions.len(), horizon * dim);
        } else {
            assert_eq!(mode, DecodeMode::Strict);
        }
    }
});
