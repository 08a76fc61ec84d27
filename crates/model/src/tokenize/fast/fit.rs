//! Training a FAST tokenizer on action chunks, as the official `UniversalActionProcessor.fit`.
//!
//! DCT (f64, ortho) of every chunk, `min_token` / `max_token` = the rounded extremes of all
//! `coefficient × scale`, `max - min <= vocab_size` required (a warning when `+ 100` exceeds it),
//! then a `ByteLevelBPETokenizer()` (ByteLevel pre-tokenizer without prefix space, ByteLevel
//! decoder and post-processor, no normalizer) trained with `BpeTrainer(vocab_size, min_frequency=2,
//! special_tokens=[], initial_alphabet=[chr(0) ..= chr(max - min)], max_token_length=10000)` on one
//! string per chunk (`chr(round(c × scale) - min_token)`, no clip). [`FastTokenizer::save`] writes
//! the files of the official `save_pretrained`, which Python `tokenizers` / transformers load.

use std::collections::HashSet;
use std::path::Path;

use tokenizers::models::bpe::{BpeTrainerBuilder, BPE};
use tokenizers::models::TrainerWrapper;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::Tokenizer;

use super::super::error::{Result, TokenizeError};
use super::{
    check_shape, round_half_even, DctPlan, FastConfig, FastTokenizer, MAX_CODE_POINT,
    PROCESSOR_CONFIG,
};

/// Settings of [`fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Coefficient multiplier (official default 10).
    pub scale: f64,
    /// BPE vocabulary size (official default 1024; physical-intelligence/fast uses 2048).
    pub vocab_size: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            scale: 10.0,
            vocab_size: 1024,
        }
    }
}

/// What [`fit`] found in the data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FitReport {
    /// Smallest rounded coefficient (the `min_token` written to the config).
    pub min_token: i64,
    /// Largest rounded coefficient.
    pub max_token: i64,
    /// Chunks used.
    pub chunks: usize,
    /// The official warning when the alphabet nearly fills the vocabulary.
    pub warning: Option<String>,
}

/// Trains a FAST tokenizer on row-major chunks given as (values, horizon, dim).
pub fn fit(
    chunks: &[(&[f64], usize, usize)],
    options: FitOptions,
) -> Result<(FastTokenizer, FitReport)> {
    if chunks.is_empty() {
        return Err(TokenizeError::Invalid("FAST fit: no action chunks".into()));
    }
    if !(options.scale.is_finite() && options.scale > 0.0) {
        return Err(TokenizeError::Invalid(format!(
            "FAST fit: scale {} must be a positive number",
            options.scale
        )));
    }
    // 1. DCT of every chunk, rounded after scaling (frequency-major).
    let mut quantized = Vec::with_capacity(chunks.len());
    let mut plans: Vec<DctPlan> = Vec::new();
    for (values, horizon, dim) in chunks {
        check_shape("actions", values.len(), *horizon, *dim)?;
        if let Some((index, value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(TokenizeError::NonFinite {
                what: "actions",
                index,
                value: *value,
            });
        }
        if !plans.iter().any(|p| p.horizon() == *horizon) {
            plans.push(DctPlan::new(*horizon));
        }
        let plan = plans
            .iter()
            .find(|p| p.horizon() == *horizon)
            .ok_or_else(|| TokenizeError::Invalid("no plan".into()))?;
        let mut coeff = vec![0.0; values.len()];
        plan.forward(values, *dim, &mut coeff);
        coeff
            .iter_mut()
            .for_each(|c| *c = round_half_even(*c * options.scale));
        quantized.push((coeff, *dim));
    }
    // 2. Range of the alphabet.
    let all = quantized.iter().flat_map(|(q, _)| q.iter().copied());
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let (min_token, max_token) = (lo as i64, hi as i64);
    let range = max_token - min_token;
    if range > options.vocab_size as i64 || range as f64 > MAX_CODE_POINT {
        return Err(TokenizeError::VocabTooSmall {
            vocab_size: options.vocab_size,
            range,
            min_token,
            max_token,
        });
    }
    let warning = (range + 100 > options.vocab_size as i64).then(|| {
        format!(
            "Initial alphabet size {range} is almost as large as the vocab size {}, consider increasing vocab size",
            options.vocab_size
        )
    });
    // 3. One string per chunk.
    let mut texts = Vec::with_capacity(quantized.len());
    for (q, dim) in &quantized {
        let mut text = String::with_capacity(q.len() * 2);
        for (position, v) in q.iter().enumerate() {
            let cp = (*v as i64 - min_token) as u32;
            let c = char::from_u32(cp).ok_or(TokenizeError::SurrogateCodePoint {
                position,
                frequency: position / dim,
                dim: position % dim,
                coefficient: *v as i64,
                code_point: cp,
            })?;
            text.push(c);
        }
        texts.push(text);
    }
    // 4. ByteLevelBPETokenizer() trained with the official trainer settings.
    let mut bpe = Tokenizer::new(BPE::default());
    bpe.with_pre_tokenizer(Some(ByteLevel::new(false, true, true)));
    bpe.with_post_processor(Some(ByteLevel::new(true, false, true)));
    bpe.with_decoder(Some(ByteLevel::new(true, true, true)));
    let alphabet: HashSet<char> = (0..=range as u32).filter_map(char::from_u32).collect();
    let trainer = BpeTrainerBuilder::new()
        .vocab_size(options.vocab_size)
        .min_frequency(2)
        .show_progress(false)
        .special_tokens(vec![])
        .initial_alphabet(alphabet)
        .max_token_length(Some(10_000))
        .build();
    let mut trainer = TrainerWrapper::BpeTrainer(trainer);
    bpe.train(&mut trainer, texts.iter())
        .map_err(|e| TokenizeError::tokenizer("FAST fit", e))?;
    let config = FastConfig {
        scale: options.scale,
        min_token,
        vocab_size: options.vocab_size,
        time_horizon: None,
        action_dim: None,
        defaulted: Vec::new(),
    };
    let report = FitReport {
        min_token,
        max_token,
        chunks: chunks.len(),
        warning,
    };
    Ok((FastTokenizer::new(bpe, config, false), report))
}

impl FastTokenizer {
    /// Writes `tokenizer.json`, `tokenizer_config.json` and `processor_config.json` into `dir`
    /// (created if needed), each through a temporary file renamed into place.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| TokenizeError::io(dir, e))?;
        let tokenizer_json = self
            .bpe
            .to_string(true)
            .map_err(|e| TokenizeError::tokenizer("FAST save", e))?;
        let tokenizer_config = serde_json::json!({
            "clean_up_tokenization_spaces": self.clean_up_spaces,
            "tokenizer_class": "PreTrainedTokenizerFast",
        });
        let pretty =
            |v: &serde_json::Value| serde_json::to_string_pretty(v).unwrap_or_default() + "\n";
        write_atomic(&dir.join("tokenizer.json"), tokenizer_json.as_bytes())?;
        write_atomic(
            &dir.join("tokenizer_config.json"),
            pretty(&tokenizer_config).as_bytes(),
        )?;
        write_atomic(
            &dir.join(PROCESSOR_CONFIG),
            pretty(&self.config.to_json()).as_bytes(),
        )?;
        Ok(())
    }
}

/// Writes `bytes` to `path` through `path.tmp` and a rename, so a reader never sees half a file.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| TokenizeError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TokenizeError::io(path, e))
}
