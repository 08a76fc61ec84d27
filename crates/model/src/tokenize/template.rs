//! A checkpoint's own chat template, rendered with minijinja configured as transformers configures
//! Jinja2 for `apply_chat_template`.
//!
//! transformers compiles templates in an `ImmutableSandboxedEnvironment(trim_blocks=True,
//! lstrip_blocks=True, extensions=[loopcontrols])` with a `tojson` filter that does not escape
//! non-ASCII (`json.dumps(ensure_ascii=False)`) and a `raise_exception` global, and renders with
//! `messages`, `tools=None`, `documents=None`, `add_generation_prompt`, the tokenizer's special
//! tokens and any extra keyword (here `enable_thinking`, passed only when set). The same is done
//! here; Python string methods (`.startswith`, `.split`, `.rstrip('\n')`, ...) come from
//! minijinja-contrib's pycompat, and `trim` / `strip()` use Python's whitespace set (which, unlike
//! Rust's, includes U+001C..U+001F).

use std::collections::BTreeMap;
use std::path::Path;

use minijinja::value::{Serde, Value as JValue};
use minijinja::{Environment, Error as JError, ErrorKind, State};
use serde::Serialize;

use super::error::{Result, TokenizeError};
use super::text::{read_json, TokenizerConfig};

/// The speaker of a chat message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// `system`.
    System,
    /// `user`.
    User,
    /// `assistant`.
    Assistant,
}

/// One item of a multimodal message content list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ContentPart {
    /// `{"type": "image"}`: the template writes the vision block (one `<|image_pad|>`).
    Image,
    /// `{"type": "text", "text": ...}`.
    Text {
        /// The text.
        text: String,
    },
}

/// Message content: a plain string or a list of parts, as in transformers' message dicts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(untagged)]
pub enum Content {
    /// `"content": "..."`.
    Text(String),
    /// `"content": [{"type": ...}, ...]`.
    Parts(Vec<ContentPart>),
}

/// A chat message `{"role": ..., "content": ...}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Message {
    /// Who speaks.
    pub role: Role,
    /// What is said.
    pub content: Content,
}

impl Message {
    /// A message with plain string content.
    pub fn text(role: Role, text: impl Into<String>) -> Self {
        Self {
            role,
            content: Content::Text(text.into()),
        }
    }

    /// A message with a list of parts.
    pub fn parts(role: Role, parts: Vec<ContentPart>) -> Self {
        Self {
            role,
            content: Content::Parts(parts),
        }
    }
}

/// Keyword arguments of `apply_chat_template` that the A1.5 prompt uses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderOptions {
    /// `add_generation_prompt`.
    pub add_generation_prompt: bool,
    /// `enable_thinking`; `None` passes nothing (the official evaluation code passes nothing).
    pub enable_thinking: Option<bool>,
}

/// A compiled chat template.
pub struct ChatTemplate {
    env: Environment<'static>,
    source: String,
    special_tokens: BTreeMap<&'static str, String>,
}

impl std::fmt::Debug for ChatTemplate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChatTemplate")
            .field("bytes", &self.source.len())
            .finish_non_exhaustive()
    }
}

const TEMPLATE_NAME: &str = "chat_template";

impl ChatTemplate {
    /// Compiles template source text.
    pub fn from_source(source: impl Into<String>) -> Result<Self> {
        let source = source.into();
        let mut env = Environment::new();
        let syntax = minijinja::syntax::SyntaxConfig::builder()
            .trim_blocks(true)
            .lstrip_blocks(true)
            .keep_trailing_newline(false)
            .build()
            .map_err(|e| TokenizeError::Template(e.to_string()))?;
        env.set_syntax(syntax);
        env.set_unknown_method_callback(python_methods);
        env.add_function(
            "raise_exception",
            |message: String| -> std::result::Result<JValue, JError> {
                Err(JError::new(ErrorKind::InvalidOperation, message))
            },
        );
        env.add_filter("tojson", tojson);
        env.add_filter("trim", python_trim_filter);
        env.add_template_owned(TEMPLATE_NAME, source.clone())
            .map_err(|e| TokenizeError::Template(describe(&e)))?;
        Ok(Self {
            env,
            source,
            special_tokens: BTreeMap::new(),
        })
    }

    /// Reads a template file (`chat_template.jinja` or any Jinja file).
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let source = std::fs::read_to_string(path).map_err(|e| TokenizeError::io(path, e))?;
        Self::from_source(source)
    }

    /// The template of a model directory, looked up as transformers 5 does: `chat_template.jinja`,
    /// then `chat_template.json` (`{"chat_template": ...}`), then `tokenizer_config.json`'s
    /// `chat_template`. The special tokens of `tokenizer_config.json` are passed to the template.
    pub fn from_dir(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let config_path = dir.join("tokenizer_config.json");
        let config = if config_path.is_file() {
            Some(TokenizerConfig::from_file(&config_path)?)
        } else {
            None
        };
        let jinja = dir.join("chat_template.jinja");
        let json = dir.join("chat_template.json");
        let mut template = if jinja.is_file() {
            Self::from_file(&jinja)?
        } else if json.is_file() {
            let value = read_json(&json)?;
            let source = value
                .get("chat_template")
                .and_then(|v| v.as_str())
                .ok_or_else(|| TokenizeError::MissingField {
                    path: json.clone(),
                    field: "chat_template",
                })?;
            Self::from_source(source)?
        } else if let Some(source) = config.as_ref().and_then(|c| c.chat_template.clone()) {
            Self::from_source(source)?
        } else {
            return Err(TokenizeError::NoChatTemplate {
                dir: dir.to_path_buf(),
            });
        };
        if let Some(config) = &config {
            template.set_special_tokens(config);
        }
        Ok(template)
    }

    /// Passes `bos_token`, `eos_token`, `pad_token`, `unk_token` to the template, as transformers
    /// passes `tokenizer.special_tokens_map`.
    pub fn set_special_tokens(&mut self, config: &TokenizerConfig) {
        let pairs = [
            ("bos_token", &config.bos_token),
            ("eos_token", &config.eos_token),
            ("pad_token", &config.pad_token),
            ("unk_token", &config.unk_token),
        ];
        self.special_tokens = pairs
            .into_iter()
            .filter_map(|(name, token)| token.clone().map(|t| (name, t)))
            .collect();
    }

    /// The template source.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Renders `messages` (`apply_chat_template(messages, tokenize=False, ...)`).
    pub fn render(&self, messages: &[Message], options: RenderOptions) -> Result<String> {
        let template = self
            .env
            .get_template(TEMPLATE_NAME)
            .map_err(|e| TokenizeError::Template(describe(&e)))?;
        let mut ctx: BTreeMap<&str, JValue> = BTreeMap::new();
        for (name, token) in &self.special_tokens {
            ctx.insert(name, JValue::from(token.as_str()));
        }
        ctx.insert("messages", JValue::from(Serde(messages)));
        ctx.insert("tools", JValue::from(()));
        ctx.insert("documents", JValue::from(()));
        ctx.insert(
            "add_generation_prompt",
            JValue::from(options.add_generation_prompt),
        );
        if let Some(thinking) = options.enable_thinking {
            ctx.insert("enable_thinking", JValue::from(thinking));
        }
        template
            .render(JValue::from(Serde(&ctx)))
            .map_err(|e| TokenizeError::Template(describe(&e)))
    }
}

fn describe(err: &JError) -> String {
    // `raise_exception` messages are the template's own words: show them as they are.
    match (err.kind(), err.detail()) {
        (ErrorKind::InvalidOperation, Some(detail)) => detail.to_owned(),
        _ => {
            let mut text = err.to_string();
            let mut source = std::error::Error::source(err);
            while let Some(inner) = source {
                text.push_str(": ");
                text.push_str(&inner.to_string());
                source = inner.source();
            }
            text
        }
    }
}

/// Python's `str.isspace`: Rust's White_Space plus the information separators U+001C..U+001F.
fn is_python_space(c: char) -> bool {
    c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)
}

/// Python's `str.strip()` with no argument.
pub(crate) fn python_strip(text: &str) -> &str {
    python_strip_with(text, None, true, true)
}

fn python_strip_with<'a>(text: &'a str, chars: Option<&str>, left: bool, right: bool) -> &'a str {
    let matches = |c: char| match chars {
        Some(set) => set.contains(c),
        None => is_python_space(c),
    };
    let text = if left {
        text.trim_start_matches(matches)
    } else {
        text
    };
    if right {
        text.trim_end_matches(matches)
    } else {
        text
    }
}

fn python_trim_filter(value: JValue, chars: Option<String>) -> std::result::Result<JValue, JError> {
    let text = value.to_string();
    let out = python_strip_with(&text, chars.as_deref(), true, true).to_owned();
    Ok(if value.is_safe() {
        JValue::from_safe_string(out)
    } else {
        JValue::from(out)
    })
}

/// String methods whose no-argument form depends on the whitespace set are done here; the rest is
/// minijinja-contrib's pycompat.
fn python_methods(
    state: &mut State,
    value: &JValue,
    method: &str,
    args: &[JValue],
) -> std::result::Result<JValue, JError> {
    if let Some(text) = value.as_str() {
        // `None` for no argument or an explicit `None`; otherwise the characters to strip.
        let chars: Option<Option<&str>> = match args {
            [] => Some(None),
            [arg] if arg.is_none() => Some(None),
            [arg] => arg.as_str().map(Some),
            _ => None,
        };
        let sides = match method {
            "strip" => Some((true, true)),
            "lstrip" => Some((true, false)),
            "rstrip" => Some((false, true)),
            _ => None,
        };
        if let (Some((left, right)), Some(chars)) = (sides, chars) {
            return Ok(JValue::from(python_strip_with(text, chars, left, right)));
        }
        if method == "split" && chars == Some(None) {
            let parts: Vec<JValue> = text
                .split(is_python_space)
                .filter(|s| !s.is_empty())
                .map(JValue::from)
                .collect();
            return Ok(JValue::from(parts));
        }
    }
    minijinja_contrib::pycompat::unknown_method_callback(state, value, method, args)
}

/// transformers' `tojson`: `json.dumps(value, ensure_ascii=False, indent=indent, sort_keys=...)`,
/// with Python's default separators `", "` and `": "` when not indented, keys in insertion order.
fn tojson(value: JValue, kwargs: minijinja::value::Kwargs) -> std::result::Result<JValue, JError> {
    let indent: Option<usize> = kwargs.get("indent")?;
    let sort_keys: Option<bool> = kwargs.get("sort_keys")?;
    let _: Option<bool> = kwargs.get("ensure_ascii")?;
    kwargs.assert_all_used()?;
    let mut out = String::new();
    write_python_json(&value, indent, sort_keys.unwrap_or(false), 0, &mut out)?;
    Ok(JValue::from_safe_string(out))
}

fn write_python_json(
    value: &JValue,
    indent: Option<usize>,
    sort: bool,
    depth: usize,
    out: &mut String,
) -> std::result::Result<(), JError> {
    use minijinja::value::ValueKind;
    let newline = |out: &mut String, depth: usize| {
        if let Some(width) = indent {
            out.push('\n');
            out.push_str(&" ".repeat(width * depth));
        }
    };
    let item_sep = if indent.is_some() { "," } else { ", " };
    let quote = |text: &str| serde_json::to_string(text).unwrap_or_default();
    match value.kind() {
        ValueKind::Undefined | ValueKind::None => out.push_str("null"),
        ValueKind::Bool => out.push_str(if value.is_true() { "true" } else { "false" }),
        ValueKind::Number => {
            let text = value.to_string();
            // Python writes floats with a fraction or exponent ("1.0", "1e+20"); minijinja's
            // Display already gives "1.0"; keep integers as they are.
            out.push_str(&text);
        }
        ValueKind::String | ValueKind::Bytes => {
            out.push_str(&quote(value.as_str().unwrap_or_default()))
        }
        ValueKind::Seq | ValueKind::Iterable => {
            let items: Vec<JValue> = value.try_iter()?.collect();
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push_str(item_sep);
                }
                newline(out, depth + 1);
                write_python_json(item, indent, sort, depth + 1, out)?;
            }
            if !items.is_empty() {
                newline(out, depth);
            }
            out.push(']');
        }
        ValueKind::Map => {
            let mut keys: Vec<JValue> = value.try_iter()?.collect();
            if sort {
                keys.sort_by_key(|k| k.to_string());
            }
            out.push('{');
            for (i, key) in keys.iter().enumerate() {
                if i > 0 {
                    out.push_str(item_sep);
                }
                newline(out, depth + 1);
                out.push_str(&quote(&key.to_string()));
                out.push_str(": ");
                write_python_json(&value.get_item(key)?, indent, sort, depth + 1, out)?;
            }
            if !keys.is_empty() {
                newline(out, depth);
            }
            out.push('}');
        }
        _ => out.push_str(&quote(&value.to_string())),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_whitespace_set() {
        assert_eq!(python_strip("\u{1f} a \u{3000}"), "a");
        assert_eq!(python_strip_with("\n\nx\n", Some("\n"), true, false), "x\n");
    }

    #[test]
    fn tojson_matches_python_separators() {
        let tpl = ChatTemplate::from_source("{{ messages[0] | tojson }}").unwrap();
        let out = tpl
            .render(
                &[Message::text(Role::User, "é <b>")],
                RenderOptions::default(),
            )
            .unwrap();
        assert_eq!(out, r#"{"role": "user", "content": "é <b>"}"#);
    }

    #[test]
    fn raise_exception_message_is_kept() {
        let tpl =
            ChatTemplate::from_source("{{ raise_exception('No messages provided.') }}").unwrap();
        let err = tpl.render(&[], RenderOptions::default()).unwrap_err();
        assert!(err.to_string().contains("No messages provided."), "{err}");
    }
}
