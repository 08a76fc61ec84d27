//! FAST action tokens (physical-intelligence/fast `UniversalActionProcessor`), token-exact with the
//! official processor.
//!
//! Encode (spec fast_state_flow.md §1.2): orthonormal DCT-II along time in f64, `× scale`, round
//! half to even, frequency-major flatten (all D dims of frequency 0, then frequency 1, ...),
//! `- min_token`, clip at 0, one `char` per coefficient, then the byte-level BPE of the saved
//! `tokenizer.json`. The BPE runs through the `tokenizers` crate, or, for the plain FAST
//! configuration, through an array implementation of the same algorithm with the same onig regex
//! (`bpe.rs`, ~10× faster, checked id for id against the crate's pipeline).
//!
//! Decode (§1.3): BPE decode → code points + min_token → (T, D) → inverse DCT, in one of three
//! [`DecodeMode`]s. The official code returns zeros for any mismatch; lerobot pads or truncates;
//! `Strict` returns a typed error.
//!
//! Errors here, where the official code raises or misbehaves: NaN/inf actions, coefficients past
//! U+10FFFF or in the surrogate range.
//!
//! Two known differences from scipy, both measured on the committed vectors:
//! - A coefficient that is *exactly* k + ½ in real arithmetic is rounded by the last bit of the DCT,
//!   which differs between this matrix DCT and scipy's FFT (3 of 2000 test chunks, all made of
//!   multiples of 1/8; the test proves they differ only at such ties).
//! - The official A1.5 trainer casts chunks to float32 before FAST, so scipy runs its DCT in float32
//!   there; this port (and the Python reference) use f64: 12 of the 2000 test chunks get other ids
//!   from a float32 DCT. Feed float64 chunks to the Python trainer to agree with Rust.

mod bpe;
mod config;
mod dct;
mod fit;
mod runs;

use std::path::Path;
use std::sync::{Arc, Mutex};

use tokenizers::Tokenizer;

pub use config::{ConfigPolicy, FastConfig, PROCESSOR_CONFIG};
pub use dct::DctPlan;
pub use fit::{fit, FitOptions, FitReport};

use super::error::{Result, TokenizeError};
use super::text::{clean_up_tokenization, read_json};
use std::ops::ControlFlow;

/// Largest Unicode scalar value.
const MAX_CODE_POINT: f64 = 0x10FFFF as f64;

/// Longest chunk accepted (the DCT plan is a T×T matrix: 32 MiB at this size). FAST chunks are a
/// few seconds of control, tens to hundreds of steps.
pub const MAX_HORIZON: usize = 2048;

/// What decode does when the tokens do not give exactly horizon × dim coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DecodeMode {
    /// The official `decode`: any failure (wrong count, negative id) gives zeros (T, D).
    /// Out-of-vocabulary ids are dropped by the BPE decoder and invalid UTF-8 becomes U+FFFD
    /// (coefficient 65533 + min_token), silently, as in the reference.
    #[default]
    Official,
    /// lerobot's `relaxed_decoding`: truncate on the right or pad with zero coefficients to T·D.
    Relaxed,
    /// A typed error for an empty list, an out-of-vocabulary or negative id, invalid UTF-8, or a
    /// wrong coefficient count.
    Strict,
}

impl std::str::FromStr for DecodeMode {
    type Err = TokenizeError;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "official" => Ok(Self::Official),
            "relaxed" => Ok(Self::Relaxed),
            "strict" => Ok(Self::Strict),
            other => Err(TokenizeError::Invalid(format!(
                "decode mode `{other}`, expected official, relaxed or strict"
            ))),
        }
    }
}

/// Why a non-strict decode did not use the coefficients as they came.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecodeNote {
    /// Official fallback to zeros (the reference prints "Error decoding tokens: ...").
    Zeros(String),
    /// Relaxed: fewer coefficients than T·D, padded with zeros.
    Padded {
        /// Coefficients decoded.
        found: usize,
        /// T·D.
        expected: usize,
    },
    /// Relaxed: more coefficients than T·D, truncated.
    Truncated {
        /// Coefficients decoded.
        found: usize,
        /// T·D.
        expected: usize,
    },
}

/// A decoded action chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// Row-major (horizon, dim) actions in the normalized space FAST was fitted in.
    pub actions: Vec<f64>,
    /// T.
    pub horizon: usize,
    /// D.
    pub dim: usize,
    /// Set when the coefficients were replaced, padded or truncated.
    pub note: Option<DecodeNote>,
}

/// A FAST tokenizer: quantization settings plus the byte-level BPE.
pub struct FastTokenizer {
    bpe: Tokenizer,
    fast_bpe: Option<bpe::FastBpe>,
    config: FastConfig,
    clean_up_spaces: bool,
    byte_level_decoder: bool,
    plans: Mutex<Vec<Arc<DctPlan>>>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<(bpe::Scratch, Vec<u8>)> = std::cell::RefCell::new(Default::default());
}

/// Runs `body` on this thread's reused scratch buffers (fresh ones if they are in use already).
fn with_scratch<R>(body: impl FnOnce(&mut (bpe::Scratch, Vec<u8>)) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => body(&mut scratch),
        Err(_) => body(&mut Default::default()),
    })
}

impl std::fmt::Debug for FastTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FastTokenizer")
            .field("config", &self.config)
            .field("vocab_size", &self.vocab_size())
            .finish_non_exhaustive()
    }
}

impl FastTokenizer {
    /// Loads a saved FAST tokenizer directory (`processor_config.json`, `tokenizer.json`, and
    /// `tokenizer_config.json` when present), refusing a config without `scale` / `min_token`.
    pub fn from_dir(dir: impl AsRef<Path>) -> Result<Self> {
        Self::from_dir_with(dir, ConfigPolicy::Strict)
    }

    /// As [`Self::from_dir`], with a choice of how missing config keys are treated.
    pub fn from_dir_with(dir: impl AsRef<Path>, policy: ConfigPolicy) -> Result<Self> {
        let dir = dir.as_ref();
        let config_path = dir.join(PROCESSOR_CONFIG);
        if !config_path.is_file() {
            return Err(TokenizeError::io(
                config_path,
                std::io::ErrorKind::NotFound.into(),
            ));
        }
        let config = FastConfig::from_file(&config_path, policy)?;
        let tokenizer_path = dir.join("tokenizer.json");
        if !tokenizer_path.is_file() {
            return Err(TokenizeError::io(
                tokenizer_path,
                std::io::ErrorKind::NotFound.into(),
            ));
        }
        let bpe = Tokenizer::from_file(&tokenizer_path)
            .map_err(|e| TokenizeError::tokenizer(tokenizer_path.display().to_string(), e))?;
        let tokenizer_config = dir.join("tokenizer_config.json");
        let clean_up_spaces = if tokenizer_config.is_file() {
            read_json(&tokenizer_config)?
                .get("clean_up_tokenization_spaces")
                .and_then(|v| v.as_bool())
                .unwrap_or(false)
        } else {
            false
        };
        Ok(Self::new(bpe, config, clean_up_spaces))
    }

    /// Assembles a tokenizer from its parts.
    pub fn new(bpe: Tokenizer, config: FastConfig, clean_up_spaces: bool) -> Self {
        let byte_level_decoder = matches!(
            bpe.get_decoder(),
            Some(tokenizers::decoders::DecoderWrapper::ByteLevel(_))
        );
        let fast_bpe = bpe::FastBpe::new(&bpe);
        Self {
            bpe,
            fast_bpe,
            config,
            clean_up_spaces,
            byte_level_decoder,
            plans: Mutex::new(Vec::new()),
        }
    }

    /// The quantization settings.
    pub fn config(&self) -> &FastConfig {
        &self.config
    }

    /// The BPE tokenizer.
    pub fn bpe(&self) -> &Tokenizer {
        &self.bpe
    }

    /// Number of BPE ids (valid FAST ids are `0..vocab_size`).
    pub fn vocab_size(&self) -> usize {
        self.bpe.get_vocab_size(true)
    }

    /// The DCT plan for `horizon` steps, built once and cached.
    pub fn plan(&self, horizon: usize) -> Arc<DctPlan> {
        let mut plans = self
            .plans
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(plan) = plans.iter().find(|p| p.horizon() == horizon) {
            return Arc::clone(plan);
        }
        let plan = Arc::new(DctPlan::new(horizon));
        plans.push(Arc::clone(&plan));
        plan
    }

    /// `DCT(actions) × scale` before rounding, row-major (frequency, dim).
    pub fn scaled_coefficients(
        &self,
        actions: &[f64],
        horizon: usize,
        dim: usize,
    ) -> Result<Vec<f64>> {
        check_shape("actions", actions.len(), horizon, dim)?;
        if let Some((index, value)) = actions.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(TokenizeError::NonFinite {
                what: "actions",
                index,
                value: *value,
            });
        }
        let mut coeff = vec![0.0; actions.len()];
        self.plan(horizon).forward(actions, dim, &mut coeff);
        let scale = self.config.scale;
        coeff.iter_mut().for_each(|c| *c *= scale);
        Ok(coeff)
    }

    /// `round_half_even(DCT(actions) × scale)`, row-major (frequency, dim): the quantized chunk.
    ///
    /// A value that is *exactly* k + ½ in real arithmetic is decided by the last bit of the DCT,
    /// which differs between this matrix DCT and scipy's FFT; such ties need rational sums of
    /// cosines (3 chunks of the 2000 test vectors, all built from multiples of 1/8) and do not arise
    /// from measured data in practice.
    pub fn quantize(&self, actions: &[f64], horizon: usize, dim: usize) -> Result<Vec<f64>> {
        let mut coeff = self.scaled_coefficients(actions, horizon, dim)?;
        coeff.iter_mut().for_each(|c| *c = round_half_even(*c));
        Ok(coeff)
    }

    /// The string the BPE sees: one char per quantized coefficient (`chr(max(q - min_token, 0))`).
    pub fn token_string(&self, actions: &[f64], horizon: usize, dim: usize) -> Result<String> {
        let quantized = self.quantize(actions, horizon, dim)?;
        self.quantized_string(&quantized, dim)
    }

    fn quantized_string(&self, quantized: &[f64], dim: usize) -> Result<String> {
        let mut text = String::with_capacity(quantized.len() * 2);
        for cp in self.code_points(quantized, dim)? {
            // Valid by construction: code_points refused surrogates and values past U+10FFFF.
            text.push(char::from_u32(cp).unwrap_or('\u{FFFD}'));
        }
        Ok(text)
    }

    /// `max(q - min_token, 0)` per coefficient, refusing what no string can hold.
    fn code_points(&self, quantized: &[f64], dim: usize) -> Result<Vec<u32>> {
        let min_token = self.config.min_token as f64;
        let dim = dim.max(1);
        let mut out = Vec::with_capacity(quantized.len());
        for (position, q) in quantized.iter().enumerate() {
            let v = (q - min_token).max(0.0);
            if v.is_nan() || v > MAX_CODE_POINT {
                return Err(TokenizeError::CodePointOutOfRange {
                    position,
                    frequency: position / dim,
                    dim: position % dim,
                    coefficient: *q,
                    code_point: v,
                });
            }
            let cp = v as u32;
            if (0xD800..=0xDFFF).contains(&cp) {
                return Err(TokenizeError::SurrogateCodePoint {
                    position,
                    frequency: position / dim,
                    dim: position % dim,
                    coefficient: *q as i64,
                    code_point: cp,
                });
            }
            out.push(cp);
        }
        Ok(out)
    }

    /// FAST ids of one row-major (horizon, dim) chunk.
    pub fn encode(&self, actions: &[f64], horizon: usize, dim: usize) -> Result<Vec<u32>> {
        let quantized = self.quantize(actions, horizon, dim)?;
        self.encode_quantized(&quantized, dim)
    }

    /// FAST ids of an already quantized chunk (integral values, row-major (frequency, dim)).
    pub fn encode_quantized(&self, quantized: &[f64], dim: usize) -> Result<Vec<u32>> {
        let Some(fast) = &self.fast_bpe else {
            return self.encode_text_via_tokenizers(&self.quantized_string(quantized, dim)?);
        };
        let min_token = self.config.min_token as f64;
        let mut out = Vec::with_capacity(quantized.len() / 4);
        if with_scratch(|s| fast.encode_quantized_letters(quantized, min_token, &mut s.0, &mut out))
        {
            return Ok(out);
        }
        let text = self.quantized_string(quantized, dim)?;
        with_scratch(|s| fast.encode(&text, &mut s.0, &mut out));
        Ok(out)
    }

    /// True when encode/decode take the array fast path (see `fast/bpe.rs`) rather than the
    /// `tokenizers` pipeline; both give the same ids, which the tests check.
    pub fn has_fast_path(&self) -> bool {
        self.fast_bpe.is_some()
    }

    /// Ids of a FAST code point string through the full `tokenizers` pipeline (the reference path).
    pub fn encode_text_via_tokenizers(&self, text: &str) -> Result<Vec<u32>> {
        let encoding = self
            .bpe
            .encode_fast(text, true)
            .map_err(|e| TokenizeError::tokenizer("FAST encode", e))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// Decoded text of ids through the full `tokenizers` pipeline (the reference path).
    pub fn decode_text_via_tokenizers(&self, ids: &[u32]) -> Result<String> {
        self.bpe
            .decode(ids, false)
            .map_err(|e| TokenizeError::tokenizer("FAST decode", e))
    }

    /// FAST ids of a chunk given as f32 values (converted exactly to f64 first).
    pub fn encode_f32(&self, actions: &[f32], horizon: usize, dim: usize) -> Result<Vec<u32>> {
        let actions: Vec<f64> = actions.iter().map(|v| f64::from(*v)).collect();
        self.encode(&actions, horizon, dim)
    }

    /// The coefficients (`ord(c) + min_token`) of a token list, as the official decode reads them.
    pub fn coefficients(&self, ids: &[u32]) -> Result<Vec<i64>> {
        let min_token = self.config.min_token;
        let of_text = |text: &str| -> Vec<i64> {
            text.chars()
                .map(|c| i64::from(u32::from(c)) + min_token)
                .collect()
        };
        let Some(fast) = &self.fast_bpe else {
            let text = self.decode_text_via_tokenizers(ids)?;
            return Ok(of_text(&self.cleaned_up(text)));
        };
        if !self.clean_up_spaces {
            if let Some(coefficients) = fast.decode_coefficients(ids, min_token) {
                return Ok(coefficients);
            }
        }
        let text = with_scratch(|s| {
            let bytes = &mut s.1;
            fast.decode_bytes(ids, bytes);
            // Valid UTF-8 (what a well-formed token list gives) is read in place; only invalid
            // bytes need the lossy copy, which puts U+FFFD where they were.
            match std::str::from_utf8(bytes) {
                Ok(text) if !self.clean_up_spaces => ControlFlow::Break(of_text(text)),
                _ => ControlFlow::Continue(String::from_utf8_lossy(bytes).into_owned()),
            }
        });
        match text {
            ControlFlow::Break(read_in_place) => Ok(read_in_place),
            ControlFlow::Continue(text) => Ok(of_text(&self.cleaned_up(text))),
        }
    }

    /// `clean_up_tokenization` when the tokenizer config asks for it.
    fn cleaned_up(&self, text: String) -> String {
        if self.clean_up_spaces {
            clean_up_tokenization(&text)
        } else {
            text
        }
    }

    /// Decodes one token list into a (horizon, dim) chunk.
    pub fn decode(
        &self,
        ids: &[u32],
        horizon: usize,
        dim: usize,
        mode: DecodeMode,
    ) -> Result<Decoded> {
        let expected = decode_shape(horizon, dim)?;
        if mode == DecodeMode::Strict {
            self.check_strict(ids)?;
        }
        let mut coeff = self.coefficients(ids)?;
        let mut note = None;
        if coeff.len() != expected {
            match mode {
                DecodeMode::Strict => {
                    return Err(TokenizeError::CoefficientCount {
                        found: coeff.len(),
                        horizon,
                        dim,
                    })
                }
                DecodeMode::Official => {
                    let reason = if coeff.len() % dim != 0 {
                        format!(
                            "cannot reshape {} coefficients into rows of {dim}",
                            coeff.len()
                        )
                    } else {
                        format!("decoded DCT coefficients have shape ({}, {dim}), expected ({horizon}, {dim})", coeff.len() / dim)
                    };
                    return Ok(self.zeros(horizon, dim, reason));
                }
                DecodeMode::Relaxed => {
                    note = Some(if coeff.len() < expected {
                        DecodeNote::Padded {
                            found: coeff.len(),
                            expected,
                        }
                    } else {
                        DecodeNote::Truncated {
                            found: coeff.len(),
                            expected,
                        }
                    });
                    coeff.resize(expected, 0);
                }
            }
        }
        let scaled: Vec<f64> = coeff
            .iter()
            .map(|c| *c as f64 / self.config.scale)
            .collect();
        let mut actions = vec![0.0; expected];
        self.plan(horizon).inverse(&scaled, dim, &mut actions);
        Ok(Decoded {
            actions,
            horizon,
            dim,
            note,
        })
    }

    /// Decodes ids that may be negative (as parsed from JSON): a negative id gives the zero
    /// fallback in the official and relaxed modes (the reference fails converting it) and an error
    /// in strict mode.
    pub fn decode_signed(
        &self,
        ids: &[i64],
        horizon: usize,
        dim: usize,
        mode: DecodeMode,
    ) -> Result<Decoded> {
        let mut unsigned = Vec::with_capacity(ids.len());
        for (position, id) in ids.iter().enumerate() {
            match u32::try_from(*id) {
                Ok(id) => unsigned.push(id),
                Err(_) if mode == DecodeMode::Strict => {
                    return Err(TokenizeError::TokenOutOfVocab {
                        position,
                        id: *id,
                        vocab_size: self.vocab_size(),
                    })
                }
                Err(_) => {
                    decode_shape(horizon, dim)?;
                    return Ok(self.zeros(
                        horizon,
                        dim,
                        format!("token id {id} at position {position} is not a valid id"),
                    ));
                }
            }
        }
        self.decode(&unsigned, horizon, dim, mode)
    }

    fn zeros(&self, horizon: usize, dim: usize, reason: String) -> Decoded {
        Decoded {
            actions: vec![0.0; horizon * dim],
            horizon,
            dim,
            note: Some(DecodeNote::Zeros(reason)),
        }
    }

    /// Strict checks done before decoding: non-empty, every id in the vocabulary, and the pieces'
    /// bytes valid UTF-8 (rebuilt as the ByteLevel decoder rebuilds them).
    fn check_strict(&self, ids: &[u32]) -> Result<()> {
        if ids.is_empty() {
            return Err(TokenizeError::EmptyTokens);
        }
        let vocab_size = self.vocab_size();
        let mut bytes = Vec::with_capacity(ids.len() * 4);
        for (position, id) in ids.iter().enumerate() {
            let Some(piece) = self.bpe.id_to_token(*id) else {
                return Err(TokenizeError::TokenOutOfVocab {
                    position,
                    id: i64::from(*id),
                    vocab_size,
                });
            };
            if self.byte_level_decoder {
                byte_level_bytes(&piece, &mut bytes);
            }
        }
        if self.byte_level_decoder {
            if let Err(e) = std::str::from_utf8(&bytes) {
                return Err(TokenizeError::InvalidUtf8 {
                    offset: e.valid_up_to(),
                });
            }
        } else {
            // Without a ByteLevel decoder the pieces are text already; a replacement character
            // is the only trace of invalid bytes.
            let text = self
                .bpe
                .decode(ids, false)
                .map_err(|e| TokenizeError::tokenizer("FAST decode", e))?;
            if let Some(offset) = text.find('\u{FFFD}') {
                return Err(TokenizeError::InvalidUtf8 { offset });
            }
        }
        Ok(())
    }
}

/// `np.around` (round half to even) for finite values. Equal to `f64::round_ties_even`, which on
/// the baseline x86-64 target (no SSE4.1) is a libm call costing more than the whole DCT: adding
/// and subtracting 2^52 makes the FPU's round-to-nearest-even do the rounding.
#[inline]
pub(super) fn round_half_even(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let magnitude = x.abs();
    if magnitude < TWO_52 {
        ((magnitude + TWO_52) - TWO_52).copysign(x)
    } else {
        x // already an integer (or NaN/inf, refused earlier)
    }
}

fn check_shape(what: &'static str, len: usize, horizon: usize, dim: usize) -> Result<()> {
    if horizon == 0 || dim == 0 || horizon > MAX_HORIZON || horizon.checked_mul(dim) != Some(len) {
        return Err(TokenizeError::Shape {
            what,
            expected: format!("({horizon}, {dim}) with 0 < horizon <= {MAX_HORIZON} and dim > 0"),
            found: format!("{len} values"),
        });
    }
    Ok(())
}

/// T·D of a decode request, refusing empty, too long or overflowing shapes.
fn decode_shape(horizon: usize, dim: usize) -> Result<usize> {
    match horizon.checked_mul(dim) {
        Some(n) if horizon > 0 && dim > 0 && horizon <= MAX_HORIZON && n <= MAX_HORIZON * 4096 => Ok(n),
        _ => Err(TokenizeError::Invalid(format!(
            "FAST decode: shape ({horizon}, {dim}) needs 0 < horizon <= {MAX_HORIZON} and 0 < dim, horizon·dim <= {}",
            MAX_HORIZON * 4096
        ))),
    }
}

/// GPT-2's byte → char table (`bytes_to_unicode`): printable Latin-1 maps to itself, the other 68
/// bytes to U+0100.. in order.
fn byte_to_char_table() -> [char; 256] {
    let mut table = ['\0'; 256];
    let mut next = 256u32;
    for b in 0..=255u8 {
        let printable =
            (b'!'..=b'~').contains(&b) || (0xA1..=0xAC).contains(&b) || (0xAE..=0xFF).contains(&b);
        let cp = if printable {
            u32::from(b)
        } else {
            next += 1;
            next - 1
        };
        table[b as usize] = char::from_u32(cp).unwrap_or('\0');
    }
    table
}

/// The bytes the ByteLevel decoder makes of one piece: its chars mapped back through the GPT-2
/// table, or (when any char is outside it) the piece's own UTF-8, as `tokenizers` does.
fn byte_level_bytes(piece: &str, out: &mut Vec<u8>) {
    static TABLE: std::sync::OnceLock<std::collections::HashMap<char, u8>> =
        std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        byte_to_char_table()
            .iter()
            .enumerate()
            .map(|(b, c)| (*c, b as u8))
            .collect()
    });
    let start = out.len();
    for c in piece.chars() {
        match table.get(&c) {
            Some(b) => out.push(*b),
            None => {
                out.truncate(start);
                out.extend_from_slice(piece.as_bytes());
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_half_even_equals_the_std_rounding() {
        let mut values = vec![
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            -2.5,
            0.49999999999999994,
            -0.0,
            0.0,
            1e300,
            -1e17,
            4503599627370495.5,
            2.5000000000000004,
        ];
        let mut state = 0x1234_5678_9abc_def0u64;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let v = f64::from_bits(state);
            if v.is_finite() {
                values.push(v);
                values.push((state % 20001) as f64 / 2.0 - 5000.0);
            }
        }
        for v in values {
            assert_eq!(
                round_half_even(v).to_bits(),
                v.round_ties_even().to_bits(),
                "{v:e}"
            );
        }
    }

    #[test]
    fn gpt2_byte_table() {
        let t = byte_to_char_table();
        assert_eq!(t[b'A' as usize], 'A');
        assert_eq!(t[0], '\u{100}');
        assert_eq!(t[b' ' as usize], 'Ġ');
        assert_eq!(t[0xC5], 'Å');
        assert_eq!(t[0xAD], '\u{143}');
        let mut seen: Vec<char> = t.to_vec();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 256);
    }
}
