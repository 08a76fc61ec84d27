//! FAST against the committed vectors of python/training/make_tokenize_vectors.py: identical ids
//! for 2000 chunks, decodes within 1e-9, the reference fit reproduced, and every bad input typed.

use std::path::{Path, PathBuf};

use internvla_model::tokenize::fast::{
    fit, ConfigPolicy, DecodeMode, DecodeNote, FastTokenizer, FitOptions,
};
use internvla_model::tokenize::TokenizeError;
use serde_json::Value;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tokenize")
}

fn fast() -> FastTokenizer {
    FastTokenizer::from_dir(fixtures().join("fast_tiny")).expect("fast_tiny loads")
}

fn vectors() -> Value {
    let text = std::fs::read_to_string(fixtures().join("fast_vectors.json")).expect("vectors");
    serde_json::from_str(&text).expect("vectors parse")
}

/// A 1-D little-endian f64 .npy (as numpy writes it).
fn read_npy_f64(path: &Path) -> Vec<f64> {
    let bytes = std::fs::read(path).expect("npy");
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).expect("header");
    assert!(
        header.contains("'<f8'") && header.contains("'fortran_order': False"),
        "{header}"
    );
    bytes[10 + header_len..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// Port of internvla_ref/testgen.py (splitmix64, IEEE-exact arithmetic in the same order).
mod testgen {
    /// The crate's SplitMix64 stream with the Python generator's own uniform and index draws.
    pub struct SplitMix64(internvla_model::rng::SeededRng);

    impl SplitMix64 {
        pub fn new(seed: u64) -> Self {
            Self(internvla_model::rng::SeededRng::new(seed))
        }
        pub fn next_u64(&mut self) -> u64 {
            self.0.next_u64()
        }
        pub fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
        }
        pub fn below(&mut self, n: usize) -> usize {
            (self.next_u64() % n as u64) as usize
        }
    }

    pub fn kind(index: usize) -> &'static str {
        match index % 20 {
            0..=11 => "smooth",
            12 | 13 => "noise",
            14 => "constant",
            15 => "large",
            16 => "negative",
            17 => "spikes",
            18 => "ramp",
            _ => "eighths",
        }
    }

    pub fn make_chunk(horizon: usize, dim: usize, index: usize) -> Vec<f64> {
        let mut rng =
            SplitMix64::new(((horizon as u64) << 40) | ((dim as u64) << 24) | index as u64);
        let (k, sub) = (index % 20, index / 20);
        let mut out = vec![0.0f64; horizon * dim];
        match k {
            0..=11 => {
                let amp = 0.05 + 0.95 * rng.uniform();
                let (mut x, mut drift) = (vec![0.0; dim], vec![0.0; dim]);
                for d in 0..dim {
                    x[d] = (2.0 * rng.uniform() - 1.0) * amp;
                    drift[d] = (2.0 * rng.uniform() - 1.0) * amp * 0.1;
                }
                for t in 0..horizon {
                    for d in 0..dim {
                        x[d] = x[d] + drift[d] + (2.0 * rng.uniform() - 1.0) * amp * 0.05;
                        out[t * dim + d] = x[d];
                    }
                }
            }
            12 | 13 => {
                let amp = if k == 12 { 1.0 } else { 0.2 };
                out.iter_mut()
                    .for_each(|v| *v = (2.0 * rng.uniform() - 1.0) * amp);
            }
            14 => {
                let variant = sub % 3;
                let level = ((sub % 17) as f64 - 8.0) * 0.125;
                for t in 0..horizon {
                    for d in 0..dim {
                        out[t * dim + d] = match variant {
                            0 => 0.0,
                            1 if t * 2 < horizon => 0.0,
                            1 => 0.5,
                            _ => level,
                        };
                    }
                }
            }
            15 => {
                let big = [20.0, 60.0, 200.0, 700.0][sub % 4];
                out.iter_mut()
                    .for_each(|v| *v = (2.0 * rng.uniform() - 1.0) * big);
            }
            16 => {
                let big = [5.0, 50.0, 300.0][sub % 3];
                out.iter_mut()
                    .for_each(|v| *v = -big * (0.5 + 0.5 * rng.uniform()));
            }
            17 => {
                for _ in 0..3 {
                    let t = rng.below(horizon);
                    let d = rng.below(dim);
                    out[t * dim + d] = (2.0 * rng.uniform() - 1.0) * 10.0;
                }
            }
            18 => {
                for t in 0..horizon {
                    for d in 0..dim {
                        out[t * dim + d] =
                            (t as f64 / horizon as f64 * 2.0 - 1.0) * ((d + 1) as f64 / dim as f64);
                    }
                }
            }
            _ => out
                .iter_mut()
                .for_each(|v| *v = rng.below(17) as f64 * 0.125 - 1.0),
        }
        out.iter().map(|v| f64::from(*v as f32)).collect()
    }

    pub fn checksum(chunk: &[f64]) -> u64 {
        chunk.iter().fold(0u64, |acc, v| {
            acc.wrapping_add(u64::from((*v as f32).to_bits()))
        })
    }
}

fn ids_of(case: &Value) -> Vec<u32> {
    case["ids"]
        .as_array()
        .expect("ids")
        .iter()
        .map(|v| v.as_u64().expect("id") as u32)
        .collect()
}

fn shape_of(case: &Value) -> (usize, usize) {
    (
        case["shape"][0].as_u64().unwrap() as usize,
        case["shape"][1].as_u64().unwrap() as usize,
    )
}

fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst <= tol, "{what}: max |diff| {worst:e} > {tol:e}");
}

#[test]
fn ids_match_the_reference_for_2000_chunks() {
    let fast = fast();
    let v = vectors();
    let cases = v["cases"].as_array().unwrap();
    assert!(cases.len() >= 2000);
    let (mut checked, mut ties) = (0, Vec::new());
    for case in cases {
        let (horizon, dim) = shape_of(case);
        let index = case["index"].as_u64().unwrap() as usize;
        let chunk = testgen::make_chunk(horizon, dim, index);
        assert_eq!(case["kind"].as_str().unwrap(), testgen::kind(index));
        assert_eq!(
            testgen::checksum(&chunk).to_string(),
            case["checksum"].as_str().unwrap(),
            "generator drift at ({horizon},{dim}) #{index}"
        );
        match fast.encode(&chunk, horizon, dim) {
            Ok(ids) => {
                assert!(
                    case.get("error").is_none(),
                    "#{index}: reference failed, Rust encoded"
                );
                let want = ids_of(case);
                if ids != want {
                    // Only an exact tie (k + 1/2 in real arithmetic, decided by the last bit of the
                    // DCT) may differ: rounding the tied coefficients the other way must give the
                    // reference ids.
                    assert!(
                        resolves_as_tie(&fast, &chunk, horizon, dim, &want),
                        "ids of ({horizon},{dim}) #{index} ({}) differ beyond a rounding tie",
                        testgen::kind(index)
                    );
                    ties.push(format!(
                        "({horizon},{dim}) #{index} {}",
                        testgen::kind(index)
                    ));
                }
            }
            Err(err) => {
                let want = case["error"]
                    .as_str()
                    .unwrap_or_else(|| panic!("#{index}: Rust failed: {err}"));
                let got = match err {
                    TokenizeError::SurrogateCodePoint { .. } => "surrogate",
                    TokenizeError::CodePointOutOfRange { .. } => "out_of_range",
                    other => panic!("#{index}: unexpected error {other}"),
                };
                assert_eq!(got, want);
            }
        }
        checked += 1;
    }
    assert_eq!(checked, cases.len());
    eprintln!(
        "{checked} chunks: ids identical except {} decided by an exact rounding tie: {ties:?}",
        ties.len()
    );
    // Exact ties need rational inputs: only the multiples-of-1/8 chunks may hit them.
    assert!(
        ties.iter().all(|t| t.ends_with("eighths")),
        "a tie outside the adversarial kind: {ties:?}"
    );
}

/// True when flipping the rounding of the coefficients within 1e-9 of k + 1/2 reproduces `want`.
fn resolves_as_tie(
    fast: &FastTokenizer,
    chunk: &[f64],
    horizon: usize,
    dim: usize,
    want: &[u32],
) -> bool {
    let scaled = fast.scaled_coefficients(chunk, horizon, dim).unwrap();
    let ties: Vec<usize> = (0..scaled.len())
        .filter(|i| ((scaled[*i] - scaled[*i].floor()) - 0.5).abs() < 1e-9)
        .collect();
    assert!(
        !ties.is_empty() && ties.len() <= 12,
        "{} near-tie coefficients",
        ties.len()
    );
    let rounded: Vec<f64> = scaled.iter().map(|v| v.round_ties_even()).collect();
    (1u32..(1 << ties.len())).any(|mask| {
        let mut q = rounded.clone();
        for (bit, i) in ties.iter().enumerate() {
            if mask & (1 << bit) != 0 {
                // The other neighbour of the tie.
                q[*i] = if q[*i] > scaled[*i] {
                    q[*i] - 1.0
                } else {
                    q[*i] + 1.0
                };
            }
        }
        fast.encode_quantized(&q, dim).unwrap() == want
    })
}

#[test]
fn fast_path_equals_the_tokenizers_pipeline() {
    let fast = fast();
    assert!(fast.has_fast_path());
    let v = vectors();
    let mut strings = Vec::new();
    for case in v["cases"].as_array().unwrap() {
        let (horizon, dim) = shape_of(case);
        let chunk = testgen::make_chunk(horizon, dim, case["index"].as_u64().unwrap() as usize);
        if let Ok(text) = fast.token_string(&chunk, horizon, dim) {
            strings.push(text);
        }
    }
    // Random strings across Unicode categories: letters, digits, spaces, punctuation, marks, CJK,
    // controls, the clip char U+0000, and the two non-letters of the shortcut range.
    let mut rng = testgen::SplitMix64::new(77);
    let pools: [&[char]; 9] = [
        &['Ţ', 'ţ', 'Ţ', 'Ŕ', 'ǿ', 'À', 'ÿ'],
        &['0', '7', '٣', '½'],
        &[' ', '\t', '\n', '\u{3000}', '\u{85}'],
        &['.', '!', '\'', '-', '×', '÷', '~'],
        &['\u{301}', '\u{64b}'],
        &['中', '文', '汉'],
        &['\0', '\u{1}', '\u{7f}'],
        &['😀', '🧱'],
        &['s', 't', 'l', 'm', 'd', 'r', 'v', 'e'],
    ];
    for _ in 0..3000 {
        let len = rng.below(60);
        let s: String = (0..len)
            .map(|_| {
                let p = pools[rng.below(pools.len())];
                p[rng.below(p.len())]
            })
            .collect();
        strings.push(s);
    }
    for text in &strings {
        let quantized: Vec<f64> = text
            .chars()
            .map(|c| f64::from(u32::from(c)) + fast.config().min_token as f64)
            .collect();
        let ids = fast.encode_quantized(&quantized, 1).unwrap();
        assert_eq!(
            ids,
            fast.encode_text_via_tokenizers(text).unwrap(),
            "encode {text:?}"
        );
        let decoded: String = fast
            .coefficients(&ids)
            .unwrap()
            .iter()
            .map(|c| char::from_u32((c - fast.config().min_token) as u32).unwrap())
            .collect();
        assert_eq!(
            decoded,
            fast.decode_text_via_tokenizers(&ids).unwrap(),
            "decode {text:?}"
        );
    }
    // Hostile id lists decode alike too (unknown ids dropped, invalid UTF-8 replaced).
    let vocab = fast.vocab_size() as u32;
    for _ in 0..500 {
        let ids: Vec<u32> = (0..rng.below(40))
            .map(|_| rng.below(vocab as usize + 10) as u32)
            .collect();
        let ours: String = fast
            .coefficients(&ids)
            .unwrap()
            .iter()
            .map(|c| char::from_u32((c - fast.config().min_token) as u32).unwrap())
            .collect();
        assert_eq!(
            ours,
            fast.decode_text_via_tokenizers(&ids).unwrap(),
            "{ids:?}"
        );
    }
}

#[test]
fn decodes_match_the_reference() {
    let fast = fast();
    let v = vectors();
    let flat = read_npy_f64(&fixtures().join("fast_decodes.npy"));
    let mut n = 0;
    for case in v["cases"].as_array().unwrap() {
        let Some(offset) = case.get("decode_offset").and_then(Value::as_u64) else {
            continue;
        };
        let (horizon, dim) = shape_of(case);
        let decoded = fast
            .decode(&ids_of(case), horizon, dim, DecodeMode::Official)
            .unwrap();
        let offset = offset as usize;
        assert_close(
            &decoded.actions,
            &flat[offset..offset + horizon * dim],
            1e-9,
            "official decode",
        );
        n += 1;
    }
    assert!(n >= 1000, "{n} decodes compared");
    for dc in v["decode_cases"].as_array().unwrap() {
        let ids: Vec<u32> = dc["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as u32)
            .collect();
        let (horizon, dim) = (
            dc["horizon"].as_u64().unwrap() as usize,
            dc["dim"].as_u64().unwrap() as usize,
        );
        for (mode, key) in [
            (DecodeMode::Official, "official_offset"),
            (DecodeMode::Relaxed, "relaxed_offset"),
        ] {
            let offset = dc[key].as_u64().unwrap() as usize;
            let got = fast.decode(&ids, horizon, dim, mode).unwrap();
            assert_close(
                &got.actions,
                &flat[offset..offset + horizon * dim],
                1e-9,
                dc["name"].as_str().unwrap(),
            );
        }
    }
}

#[test]
fn round_trip_reproduces_the_quantized_chunk() {
    let fast = fast();
    let scale = fast.config().scale;
    for (horizon, dim) in [(50, 32), (10, 7)] {
        for index in 0..200 {
            let chunk = testgen::make_chunk(horizon, dim, index);
            let quantized = fast.quantize(&chunk, horizon, dim).unwrap();
            let min = fast.config().min_token as f64;
            if quantized.iter().any(|q| *q < min) {
                continue; // clipped at 0: not invertible by design
            }
            let ids = fast.encode(&chunk, horizon, dim).unwrap();
            let coefficients = fast.coefficients(&ids).unwrap();
            assert_eq!(
                coefficients.iter().map(|c| *c as f64).collect::<Vec<_>>(),
                quantized,
                "#{index}"
            );
            let decoded = fast.decode(&ids, horizon, dim, DecodeMode::Strict).unwrap();
            let mut expect = vec![0.0; chunk.len()];
            let scaled: Vec<f64> = quantized.iter().map(|q| q / scale).collect();
            fast.plan(horizon).inverse(&scaled, dim, &mut expect);
            assert_close(&decoded.actions, &expect, 1e-12, "round trip");
            // The quantization error is at most half a step per coefficient.
            assert_close(
                &decoded.actions,
                &chunk,
                0.5 / scale * (horizon * dim) as f64,
                "near the input",
            );
        }
    }
}

#[test]
fn worked_example_of_the_spec() {
    // fast_state_flow.md §1.2: stream 5,-10,-2,0,0,0,0,0 -> code points 359,344,352,354x5.
    let fast = fast();
    let x = [0.1, -0.5, 0.2, -0.5, 0.3, -0.5, 0.4, -0.5];
    let text = fast.token_string(&x, 4, 2).unwrap();
    let cps: Vec<u32> = text.chars().map(u32::from).collect();
    assert_eq!(cps, vec![359, 344, 352, 354, 354, 354, 354, 354]);
    assert_eq!(text, "ŧŘŠŢŢŢŢŢ");
}

#[test]
fn fit_reproduces_the_reference_fit() {
    // No multiples-of-1/8 chunks: an exact rounding tie would change the training strings.
    const KINDS: [&str; 5] = ["smooth", "noise", "constant", "spikes", "ramp"];
    let mut chunks = Vec::new();
    for ((horizon, dim), count) in [((10, 7), 300), ((50, 32), 60)] {
        for i in 0..count {
            if KINDS.contains(&testgen::kind(i)) {
                chunks.push((testgen::make_chunk(horizon, dim, i), horizon, dim));
            }
        }
    }
    let refs: Vec<(&[f64], usize, usize)> = chunks
        .iter()
        .map(|(c, h, d)| (c.as_slice(), *h, *d))
        .collect();
    let (fitted, report) = fit(
        &refs,
        FitOptions {
            scale: 10.0,
            vocab_size: 1024,
        },
    )
    .unwrap();
    let reference = FastTokenizer::from_dir(fixtures().join("fast_fit_reference")).unwrap();
    let dir = scratch("fit_save");
    fitted.save(&dir).unwrap();
    assert_eq!(report.min_token, reference.config().min_token);
    assert_eq!(fitted.vocab_size(), reference.vocab_size());
    let model = |t: &FastTokenizer| -> Value {
        let json: Value = serde_json::from_str(&t.bpe().to_string(false).unwrap()).unwrap();
        json["model"].clone()
    };
    // The same tokenizer: vocabulary with the same ids and the same merges in the same order.
    let (ours, theirs) = (model(&fitted), model(&reference));
    assert_eq!(
        ours["vocab"], theirs["vocab"],
        "vocabulary differs from the reference fit"
    );
    assert_eq!(
        ours["merges"], theirs["merges"],
        "merges differ from the reference fit"
    );
    // Saved files load back and encode the same.
    let loaded = FastTokenizer::from_dir(&dir).unwrap();
    for (c, h, d) in refs.iter().take(20) {
        let ids = loaded.encode(c, *h, *d).unwrap();
        assert_eq!(ids, fitted.encode(c, *h, *d).unwrap());
        assert_eq!(
            loaded
                .decode(&ids, *h, *d, DecodeMode::Strict)
                .unwrap()
                .actions
                .len(),
            h * d
        );
    }
}

#[test]
fn fit_refuses_a_vocab_smaller_than_the_range() {
    let wide = vec![0.0, 100.0, -100.0, 0.0];
    let err = fit(
        &[(&wide, 4, 1)],
        FitOptions {
            scale: 10.0,
            vocab_size: 64,
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, TokenizeError::VocabTooSmall { vocab_size: 64, .. }),
        "{err}"
    );
    assert!(matches!(
        fit(&[], FitOptions::default()),
        Err(TokenizeError::Invalid(_))
    ));
    let nan = [f64::NAN];
    assert!(matches!(
        fit(&[(&nan, 1, 1)], FitOptions::default()),
        Err(TokenizeError::NonFinite { .. })
    ));
}

// ------------------------------------------------------------------------------- bad input

#[test]
fn non_finite_actions_are_refused() {
    let fast = fast();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut x = vec![0.1; 70];
        x[33] = bad;
        let err = fast.encode(&x, 10, 7).unwrap_err();
        assert!(
            matches!(
                err,
                TokenizeError::NonFinite {
                    what: "actions",
                    index: 33,
                    ..
                }
            ),
            "{err}"
        );
    }
}

#[test]
fn code_points_past_unicode_or_in_surrogates_are_refused() {
    let fast = fast();
    // T = D = 1: the DCT is the identity, so q = round(10 x) and the code point is q + 354.
    let err = fast.encode(&[1.0e6], 1, 1).unwrap_err();
    assert!(
        matches!(err, TokenizeError::CodePointOutOfRange { position: 0, .. }),
        "{err}"
    );
    let err = fast
        .encode(&[(0xD800 - 354) as f64 / 10.0], 1, 1)
        .unwrap_err();
    assert!(
        matches!(
            err,
            TokenizeError::SurrogateCodePoint {
                code_point: 0xD800,
                ..
            }
        ),
        "{err}"
    );
    let err = fast
        .encode(&[(0xDFFF - 354) as f64 / 10.0], 1, 1)
        .unwrap_err();
    assert!(
        matches!(
            err,
            TokenizeError::SurrogateCodePoint {
                code_point: 0xDFFF,
                ..
            }
        ),
        "{err}"
    );
    // Just outside the surrogates and at the last code point: fine.
    assert!(fast.encode(&[(0xE000 - 354) as f64 / 10.0], 1, 1).is_ok());
    assert!(fast.encode(&[(0x10FFFF - 354) as f64 / 10.0], 1, 1).is_ok());
}

#[test]
fn wrong_shapes_are_refused() {
    let fast = fast();
    for (len, h, d) in [(69, 10, 7), (70, 0, 7), (0, 0, 0), (70, 7, 0)] {
        let err = fast.encode(&vec![0.0; len], h, d).unwrap_err();
        assert!(matches!(err, TokenizeError::Shape { .. }), "{err}");
    }
    for mode in [
        DecodeMode::Official,
        DecodeMode::Relaxed,
        DecodeMode::Strict,
    ] {
        for (h, d) in [(0, 7), (7, 0), (1 << 20, 1), (2048, usize::MAX)] {
            assert!(
                matches!(
                    fast.decode(&[1, 2], h, d, mode),
                    Err(TokenizeError::Invalid(_))
                ),
                "({h}, {d})"
            );
            assert!(matches!(
                fast.decode_signed(&[-1], h, d, mode),
                Err(TokenizeError::Invalid(_)) | Err(TokenizeError::TokenOutOfVocab { .. })
            ));
        }
    }
    assert!(
        matches!(
            fast.encode(&[0.0; 4096], 4096, 1),
            Err(TokenizeError::Shape { .. })
        ),
        "horizon past MAX_HORIZON"
    );
}

#[test]
fn wrong_count_per_mode() {
    let fast = fast();
    let chunk = testgen::make_chunk(10, 7, 3);
    let ids = fast.encode(&chunk, 10, 7).unwrap();
    // Decoding a (10,7) chunk as (50,32): too few coefficients.
    let official = fast.decode(&ids, 50, 32, DecodeMode::Official).unwrap();
    assert!(official.actions.iter().all(|v| *v == 0.0));
    assert!(matches!(official.note, Some(DecodeNote::Zeros(_))));
    let relaxed = fast.decode(&ids, 50, 32, DecodeMode::Relaxed).unwrap();
    assert_eq!(
        relaxed.note,
        Some(DecodeNote::Padded {
            found: 70,
            expected: 1600
        })
    );
    let err = fast.decode(&ids, 50, 32, DecodeMode::Strict).unwrap_err();
    assert!(
        matches!(
            err,
            TokenizeError::CoefficientCount {
                found: 70,
                horizon: 50,
                dim: 32
            }
        ),
        "{err}"
    );
    let relaxed = fast.decode(&ids, 5, 7, DecodeMode::Relaxed).unwrap();
    assert_eq!(
        relaxed.note,
        Some(DecodeNote::Truncated {
            found: 70,
            expected: 35
        })
    );
}

#[test]
fn empty_token_list_per_mode() {
    let fast = fast();
    let official = fast.decode(&[], 10, 7, DecodeMode::Official).unwrap();
    assert!(
        official.actions.iter().all(|v| *v == 0.0)
            && matches!(official.note, Some(DecodeNote::Zeros(_)))
    );
    let relaxed = fast.decode(&[], 10, 7, DecodeMode::Relaxed).unwrap();
    assert!(relaxed.actions.iter().all(|v| *v == 0.0));
    assert!(matches!(
        fast.decode(&[], 10, 7, DecodeMode::Strict),
        Err(TokenizeError::EmptyTokens)
    ));
}

#[test]
fn out_of_vocabulary_and_negative_ids_per_mode() {
    let fast = fast();
    let vocab = fast.vocab_size() as u32;
    let ids = fast.encode(&testgen::make_chunk(10, 7, 0), 10, 7).unwrap();
    let mut bad = ids.clone();
    bad.insert(1, vocab + 3);
    // Official: the BPE decoder drops the id silently; the count then no longer fits -> zeros.
    let official = fast.decode(&bad, 10, 7, DecodeMode::Official).unwrap();
    assert_eq!(
        official,
        fast.decode(&ids, 10, 7, DecodeMode::Official).unwrap(),
        "a dropped id leaves the rest"
    );
    let err = fast.decode(&bad, 10, 7, DecodeMode::Strict).unwrap_err();
    assert!(
        matches!(err, TokenizeError::TokenOutOfVocab { position: 1, .. }),
        "{err}"
    );
    let signed: Vec<i64> = ids.iter().map(|i| i64::from(*i)).chain([-1]).collect();
    for mode in [DecodeMode::Official, DecodeMode::Relaxed] {
        let out = fast.decode_signed(&signed, 10, 7, mode).unwrap();
        assert!(
            out.actions.iter().all(|v| *v == 0.0) && matches!(out.note, Some(DecodeNote::Zeros(_)))
        );
    }
    let err = fast
        .decode_signed(&signed, 10, 7, DecodeMode::Strict)
        .unwrap_err();
    assert!(
        matches!(err, TokenizeError::TokenOutOfVocab { id: -1, .. }),
        "{err}"
    );
    let huge = [i64::from(u32::MAX) + 1];
    assert!(fast
        .decode_signed(&huge, 1, 1, DecodeMode::Official)
        .unwrap()
        .note
        .is_some());
}

#[test]
fn invalid_utf8_per_mode() {
    let fast = fast();
    let lone = fast
        .bpe()
        .token_to_id("Å")
        .expect("byte char 0xC5 is in the vocab");
    // 70 lone lead bytes: 70 U+FFFD, the count fits, the official decode "succeeds".
    let official = fast
        .decode(&vec![lone; 70], 10, 7, DecodeMode::Official)
        .unwrap();
    assert!(official.note.is_none());
    let coeff = fast.coefficients(&vec![lone; 70]).unwrap();
    assert!(coeff.iter().all(|c| *c == 0xFFFD + fast.config().min_token));
    let err = fast
        .decode(&vec![lone; 70], 10, 7, DecodeMode::Strict)
        .unwrap_err();
    assert!(
        matches!(err, TokenizeError::InvalidUtf8 { offset: 0 }),
        "{err}"
    );
}

#[test]
fn missing_or_malformed_processor_config() {
    let tokenizer_json = fixtures().join("fast_tiny/tokenizer.json");
    let cases: [(&str, Option<&str>); 5] = [
        ("missing", None),
        ("malformed", Some("{\"scale\": 10, \"min_token\": ")),
        ("no_min_token", Some(r#"{"scale": 10, "vocab_size": 2048}"#)),
        ("bad_scale", Some(r#"{"scale": "ten", "min_token": -354}"#)),
        ("ok", Some(r#"{"scale": 10, "min_token": -354}"#)),
    ];
    for (name, config) in cases {
        let dir = scratch(&format!("config_{name}"));
        std::fs::copy(&tokenizer_json, dir.join("tokenizer.json")).unwrap();
        if let Some(text) = config {
            std::fs::write(dir.join("processor_config.json"), text).unwrap();
        }
        let strict = FastTokenizer::from_dir(&dir);
        let official = FastTokenizer::from_dir_with(&dir, ConfigPolicy::OfficialDefaults);
        match name {
            "missing" => {
                assert!(matches!(strict, Err(TokenizeError::Io { .. })));
                assert!(matches!(official, Err(TokenizeError::Io { .. })));
            }
            "malformed" => {
                assert!(matches!(strict, Err(TokenizeError::Json { .. })));
                assert!(matches!(official, Err(TokenizeError::Json { .. })));
            }
            "no_min_token" => {
                assert!(matches!(
                    strict,
                    Err(TokenizeError::MissingField {
                        field: "min_token",
                        ..
                    })
                ));
                let t = official.unwrap();
                assert_eq!(
                    (t.config().min_token, t.config().defaulted.clone()),
                    (0, vec!["min_token"])
                );
            }
            "bad_scale" => assert!(matches!(
                strict,
                Err(TokenizeError::InvalidField { field: "scale", .. })
            )),
            _ => assert_eq!(strict.unwrap().config().min_token, -354),
        }
    }
    // A missing tokenizer.json is an I/O error too.
    let dir = scratch("config_no_tokenizer");
    std::fs::write(
        dir.join("processor_config.json"),
        r#"{"scale": 10, "min_token": 0}"#,
    )
    .unwrap();
    assert!(matches!(
        FastTokenizer::from_dir(&dir),
        Err(TokenizeError::Io { .. })
    ));
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("tokenize")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
