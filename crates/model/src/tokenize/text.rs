//! The text tokenizer of the VLM (a Hugging Face `tokenizer.json` through the `tokenizers` crate)
//! and the A1.5 vocabulary extension `<robot_action_0..2047>`.
//!
//! Official behaviour (`action_tokens.py`): the base Qwen3.5 tokenizer has length 248077; the 2048
//! tokens are added as special tokens and must land on ids `base_len + k`
//! ([`QWEN35_BASE_VOCAB_LEN`] + k = 248077..=250124). The embedding and LM head are then resized to
//! at least 250125 rows (250368 from the official 248320-row checkpoint), so the row count is read
//! from the checkpoint tensor, never assumed: see [`ActionVocab::check_embedding_rows`].

use std::path::{Path, PathBuf};

use serde_json::Value;
use tokenizers::{AddedToken, Tokenizer};

use super::error::{Result, TokenizeError};

/// Length of the real Qwen3.5 tokenizer (`len(tokenizer)`) before the action tokens are added.
/// `<robot_action_0>` is id 248077 there. The mapping itself always uses the loaded tokenizer's
/// own length, so a smaller test tokenizer works the same way.
pub const QWEN35_BASE_VOCAB_LEN: u32 = 248_077;

/// Number of FAST action tokens (`<robot_action_0>` ... `<robot_action_2047>`).
pub const NUM_ACTION_TOKENS: u32 = 2048;

/// The text of action token `k`: `<robot_action_k>`.
pub fn action_token(k: u32) -> String {
    format!("<robot_action_{k}>")
}

/// Where the robot action tokens sit in the text vocabulary: FAST id k ↔ `base_len + k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionVocab {
    /// Id of `<robot_action_0>`, equal to the tokenizer length before the tokens were added.
    pub base_len: u32,
    /// Number of action tokens (2048).
    pub count: u32,
}

impl ActionVocab {
    /// Text vocabulary id of FAST token `fast_id`.
    pub fn text_id(&self, fast_id: u32) -> Result<u32> {
        if fast_id >= self.count {
            return Err(TokenizeError::Invalid(format!(
                "FAST id {fast_id} is outside 0..{} (the robot action tokens)",
                self.count
            )));
        }
        Ok(self.base_len + fast_id)
    }

    /// FAST id of a text vocabulary id, `None` when the id is not an action token.
    pub fn fast_id(&self, text_id: u32) -> Option<u32> {
        text_id
            .checked_sub(self.base_len)
            .filter(|k| *k < self.count)
    }

    /// True for ids in `base_len ..= base_len + count - 1`.
    pub fn contains(&self, text_id: u32) -> bool {
        self.fast_id(text_id).is_some()
    }

    /// Last action token id (250124 for Qwen3.5).
    pub fn last_id(&self) -> u32 {
        self.base_len + self.count - 1
    }

    /// The checkpoint's embedding (and LM head) must have a row for every action token. `rows` is
    /// the first dimension of the embedding tensor read from the checkpoint.
    pub fn check_embedding_rows(&self, rows: usize) -> Result<()> {
        let needed = (self.base_len + self.count) as usize;
        if rows < needed {
            return Err(TokenizeError::EmbeddingRows { rows, needed });
        }
        Ok(())
    }
}

/// Settings of `tokenizer_config.json` that change ids or padding.
#[derive(Debug, Clone, Default)]
pub struct TokenizerConfig {
    /// `pad_token` (Qwen3.5: `<|endoftext|>`).
    pub pad_token: Option<String>,
    /// `eos_token`.
    pub eos_token: Option<String>,
    /// `bos_token`.
    pub bos_token: Option<String>,
    /// `unk_token`.
    pub unk_token: Option<String>,
    /// `padding_side`: true when "left" (transformers' default is "right").
    pub pad_left: bool,
    /// `clean_up_tokenization_spaces` (applied by [`TextTokenizer::decode`]).
    pub clean_up_tokenization_spaces: bool,
    /// `chat_template` when it is stored in the config (older checkpoints).
    pub chat_template: Option<String>,
}

impl TokenizerConfig {
    /// Reads `tokenizer_config.json`; special tokens may be strings or `{"content": ...}` objects.
    pub fn from_file(path: &Path) -> Result<Self> {
        let value = read_json(path)?;
        let token = |key: &str| -> Option<String> {
            match value.get(key)? {
                Value::String(s) => Some(s.clone()),
                Value::Object(o) => o.get("content")?.as_str().map(str::to_owned),
                _ => None,
            }
        };
        let chat_template = match value.get("chat_template") {
            Some(Value::String(s)) => Some(s.clone()),
            // A list of named templates: take "default" as transformers does.
            Some(Value::Array(items)) => items.iter().find_map(|item| {
                (item.get("name")?.as_str()? == "default")
                    .then(|| item.get("template")?.as_str().map(str::to_owned))?
            }),
            _ => None,
        };
        Ok(Self {
            pad_token: token("pad_token"),
            eos_token: token("eos_token"),
            bos_token: token("bos_token"),
            unk_token: token("unk_token"),
            pad_left: value.get("padding_side").and_then(Value::as_str) == Some("left"),
            clean_up_tokenization_spaces: value
                .get("clean_up_tokenization_spaces")
                .and_then(Value::as_bool)
                .unwrap_or(false),
            chat_template,
        })
    }
}

/// A Hugging Face tokenizer (`tokenizer.json`) with the settings transformers applies around it.
pub struct TextTokenizer {
    inner: Tokenizer,
    config: TokenizerConfig,
    action_vocab: Option<ActionVocab>,
}

impl std::fmt::Debug for TextTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextTokenizer")
            .field("len", &self.len())
            .field("action_vocab", &self.action_vocab)
            .finish_non_exhaustive()
    }
}

impl TextTokenizer {
    /// Loads a `tokenizer.json` alone (no `tokenizer_config.json` settings).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if !path.is_file() {
            return Err(TokenizeError::io(path, std::io::ErrorKind::NotFound.into()));
        }
        let inner = Tokenizer::from_file(path)
            .map_err(|e| TokenizeError::tokenizer(path.display().to_string(), e))?;
        let mut tokenizer = Self {
            inner,
            config: TokenizerConfig::default(),
            action_vocab: None,
        };
        tokenizer.action_vocab = tokenizer.find_action_tokens()?;
        Ok(tokenizer)
    }

    /// Loads `dir/tokenizer.json` and, when present, `dir/tokenizer_config.json`.
    pub fn from_dir(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let mut tokenizer = Self::from_file(dir.join("tokenizer.json"))?;
        let config = dir.join("tokenizer_config.json");
        if config.is_file() {
            tokenizer.config = TokenizerConfig::from_file(&config)?;
        }
        Ok(tokenizer)
    }

    /// The `tokenizer_config.json` settings.
    pub fn config(&self) -> &TokenizerConfig {
        &self.config
    }

    /// `len(tokenizer)`: base vocabulary plus added tokens.
    pub fn len(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// True when the vocabulary is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The wrapped `tokenizers` tokenizer.
    pub fn inner(&self) -> &Tokenizer {
        &self.inner
    }

    /// Token ids of `text` as transformers' `tokenizer(text)["input_ids"]` gives them
    /// (post-processor applied; Qwen's adds nothing).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let encoding = self
            .inner
            .encode_fast(text, true)
            .map_err(|e| TokenizeError::tokenizer("encode", e))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// Text of `ids` (`tokenizer.decode(ids, skip_special_tokens=...)`).
    pub fn decode(&self, ids: &[u32], skip_special_tokens: bool) -> Result<String> {
        let text = self
            .inner
            .decode(ids, skip_special_tokens)
            .map_err(|e| TokenizeError::tokenizer("decode", e))?;
        Ok(if self.config.clean_up_tokenization_spaces {
            clean_up_tokenization(&text)
        } else {
            text
        })
    }

    /// Id of a token given by its text (for example `<|image_pad|>`).
    pub fn token_id(&self, token: &str) -> Result<u32> {
        self.inner
            .token_to_id(token)
            .ok_or_else(|| TokenizeError::UnknownToken {
                token: token.to_owned(),
            })
    }

    /// Id of the padding token of `tokenizer_config.json`, if it names one.
    pub fn pad_token_id(&self) -> Result<Option<u32>> {
        self.config
            .pad_token
            .as_deref()
            .map(|t| self.token_id(t))
            .transpose()
    }

    /// The action tokens, once present (loaded from a saved tokenizer or added by
    /// [`Self::add_action_tokens`]).
    pub fn action_vocab(&self) -> Option<ActionVocab> {
        self.action_vocab
    }

    /// `ensure_qwen35_action_tokens`: adds `<robot_action_0..2047>` as special tokens unless they
    /// are already there, and checks they occupy `base_len..base_len+2048` where `base_len` is the
    /// tokenizer length before adding (248077 for Qwen3.5). A partial set is an error.
    pub fn add_action_tokens(&mut self) -> Result<ActionVocab> {
        if let Some(vocab) = self.action_vocab {
            return Ok(vocab);
        }
        let base_len = u32::try_from(self.len()).map_err(|_| {
            TokenizeError::ActionTokens(format!("vocabulary of {} tokens is too large", self.len()))
        })?;
        let tokens: Vec<AddedToken> = (0..NUM_ACTION_TOKENS)
            .map(|k| AddedToken::from(action_token(k), true))
            .collect();
        self.inner.add_special_tokens(&tokens);
        let vocab = ActionVocab {
            base_len,
            count: NUM_ACTION_TOKENS,
        };
        self.check_action_ids(vocab)?;
        self.action_vocab = Some(vocab);
        Ok(vocab)
    }

    fn find_action_tokens(&self) -> Result<Option<ActionVocab>> {
        let Some(first) = self.inner.token_to_id(&action_token(0)) else {
            if (1..NUM_ACTION_TOKENS).any(|k| self.inner.token_to_id(&action_token(k)).is_some()) {
                return Err(TokenizeError::ActionTokens(
                    "a partial set is present (no <robot_action_0>)".into(),
                ));
            }
            return Ok(None);
        };
        let vocab = ActionVocab {
            base_len: first,
            count: NUM_ACTION_TOKENS,
        };
        self.check_action_ids(vocab)?;
        Ok(Some(vocab))
    }

    fn check_action_ids(&self, vocab: ActionVocab) -> Result<()> {
        for k in 0..vocab.count {
            let want = vocab.base_len + k;
            match self.inner.token_to_id(&action_token(k)) {
                Some(id) if id == want => {}
                Some(id) => {
                    return Err(TokenizeError::ActionTokens(format!(
                        "<robot_action_{k}> has id {id}, expected {want}"
                    )))
                }
                None => {
                    return Err(TokenizeError::ActionTokens(format!(
                        "<robot_action_{k}> is missing (partial set)"
                    )))
                }
            }
        }
        Ok(())
    }
}

/// transformers' `clean_up_tokenization`: removes the space before some punctuation and contractions.
pub fn clean_up_tokenization(text: &str) -> String {
    const PAIRS: [(&str, &str); 10] = [
        (" .", "."),
        (" ?", "?"),
        (" !", "!"),
        (" ,", ","),
        (" ' ", "'"),
        (" n't", "n't"),
        (" 'm", "'m"),
        (" 's", "'s"),
        (" 've", "'ve"),
        (" 're", "'re"),
    ];
    PAIRS
        .iter()
        .fold(text.to_owned(), |acc, (from, to)| acc.replace(from, to))
}

pub(crate) fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| TokenizeError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| TokenizeError::Json {
        path: PathBuf::from(path),
        message: e.to_string(),
    })
}
