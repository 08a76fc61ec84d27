//! The A1.5 prompt, built as the official `InternVLAA15ChatProcessorTransformFn` builds it
//! (transform_internvla_a1_5.py; spec official_model.md §1.5, §5).
//!
//! User text: `"Task: " + task` [+ `"; " + language_memory`] + `"; Control Mode: <{mode}>"` +
//! `"; State: {bins}"` + `"; Output: <Subtask, Action>"` (evaluation). Messages: the system string
//! [`SYSTEM_MESSAGE`], a user turn with one `{"type": "image"}` per *valid* view followed by the
//! text, and (training with labels) an assistant turn `[{"type": "text", "text": ...}]`. They are
//! rendered by the model's own chat template ([`ChatTemplate`]) with `add_generation_prompt` and
//! `enable_thinking` left unset by default, tokenized, and each `<|image_pad|>` is expanded to the
//! view's token count (64 for a 256×256 view) — the same ids the Qwen3-VL processor produces by
//! expanding the text before tokenizing, because `<|image_pad|>` is an added token.
//!
//! Training layouts follow the official label rules: with a FAST span the assistant text is the
//! `<robot_action_k>` tokens (after `"{subtask}; "` when there is a subtask too); labels are -100
//! before the first action token (FAST only) or over the generation prompt (subtask labels), and
//! over padding; `fast_token_mask` covers the first action token to the end of the valid tokens.
//! One official quirk is kept: vision blocks are masked by *position* for missing slots, so a
//! missing middle view masks the next real image (`mask_missing_views`).

use std::path::Path;

use super::error::{Result, TokenizeError};
use super::state::{state_text, MAX_STATE_DIM};
use super::template::{python_strip, ChatTemplate, ContentPart, Message, RenderOptions, Role};
use super::text::{action_token, ActionVocab, TextTokenizer};

/// `SYSTEM_MESSAGE` of `lerobot/transforms/constants.py`.
pub const SYSTEM_MESSAGE: &str = "You are a helpful physical assistant.";
/// The image placeholder token the template writes once per image.
pub const IMAGE_PAD: &str = "<|image_pad|>";
/// Opens a vision block.
pub const VISION_START: &str = "<|vision_start|>";
/// Closes a vision block.
pub const VISION_END: &str = "<|vision_end|>";
/// LLM tokens per view: a 224² view is resized to 256², 16×16 patches, 2×2 merge → 8×8.
pub const IMAGE_TOKENS_PER_VIEW: usize = 64;
/// Camera slots of the policy (image0 head, image1 left wrist, image2 right wrist).
pub const MAX_VIEWS: usize = 3;
/// Largest per-view image token count accepted (a 1792×1792 view at merge 2, patch 16).
pub const MAX_IMAGE_TOKENS: usize = 12_544;
/// `max_prompt_length` of the dataset config (training pads to it).
pub const DEFAULT_MAX_LENGTH: usize = 650;
/// The output request written at evaluation.
pub const EVAL_OUTPUT: &str = "<Subtask, Action>";

/// What one observation contributes to the prompt.
#[derive(Debug, Clone, PartialEq)]
pub struct A15Prompt {
    /// The task instruction, used as given.
    pub task: String,
    /// The normalized state in its original (not reordered) dimension order.
    pub state: Vec<f32>,
    /// Control mode text between `<` and `>`: `joint`, `end_effector` or `vqa`.
    pub mode: String,
    /// Which camera slots hold a real image (`image{i}_mask`), at most [`MAX_VIEWS`].
    pub views: Vec<bool>,
    /// Optional language memory (a training annotation), inserted after the task when non-blank.
    pub language_memory: Option<String>,
    /// Pad the state with zeros to this many values before binning (32).
    pub max_state_dim: usize,
}

impl A15Prompt {
    /// A prompt in `joint` mode with the first view valid.
    pub fn new(task: impl Into<String>, state: Vec<f32>) -> Self {
        Self {
            task: task.into(),
            state,
            mode: "joint".into(),
            views: vec![true, false, false],
            language_memory: None,
            max_state_dim: MAX_STATE_DIM,
        }
    }

    /// Sets the control mode.
    pub fn with_mode(mut self, mode: impl Into<String>) -> Self {
        self.mode = mode.into();
        self
    }

    /// The first `n` of the three slots are valid views.
    pub fn with_views(mut self, n: usize) -> Self {
        self.views = (0..MAX_VIEWS.max(n)).map(|i| i < n).collect();
        self
    }

    /// Explicit slot validity (for a missing middle view, `[true, false, true]`).
    pub fn with_view_mask(mut self, views: Vec<bool>) -> Self {
        self.views = views;
        self
    }

    /// Pads the state to `max_state_dim` values before binning (the policy config's
    /// `max_state_dim`; the official processor pads to the config's value, not to 32).
    pub fn with_max_state_dim(mut self, max_state_dim: usize) -> Self {
        self.max_state_dim = max_state_dim;
        self
    }

    /// Sets the language memory.
    pub fn with_language_memory(mut self, memory: impl Into<String>) -> Self {
        self.language_memory = Some(memory.into());
        self
    }

    /// Number of images the prompt carries (valid views).
    pub fn num_images(&self) -> usize {
        self.views.iter().filter(|v| **v).count()
    }

    /// The user text, ending with `"; Output: " + output` when `output` is given.
    pub fn user_text(&self, output: Option<&str>) -> Result<String> {
        let mut text = format!("Task: {}", self.task);
        if let Some(memory) = &self.language_memory {
            // `str(memory).strip()`: the official code inserts the stripped memory when non-blank.
            let memory = python_strip(memory);
            if !memory.is_empty() {
                text.push_str("; ");
                text.push_str(memory);
            }
        }
        text.push_str(&format!("; Control Mode: <{}>", self.mode));
        text.push_str("; ");
        text.push_str(&state_text(&self.state, self.max_state_dim)?);
        if let Some(output) = output {
            text.push_str("; Output: ");
            text.push_str(output);
        }
        Ok(text)
    }

    fn messages(&self, user_text: String, assistant: Option<String>) -> Vec<Message> {
        let mut parts: Vec<ContentPart> =
            (0..self.num_images()).map(|_| ContentPart::Image).collect();
        parts.push(ContentPart::Text { text: user_text });
        let mut messages = vec![
            Message::text(Role::System, SYSTEM_MESSAGE),
            Message::parts(Role::User, parts),
        ];
        if let Some(text) = assistant {
            messages.push(Message::parts(
                Role::Assistant,
                vec![ContentPart::Text { text }],
            ));
        }
        messages
    }
}

/// Supervision targets of a training sample.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrainTargets {
    /// The subtask text; blank counts as absent (as `str(...).strip() != ""` officially).
    pub subtask: Option<String>,
    /// FAST ids of the action chunk (empty: no FAST labels).
    pub fast_ids: Vec<u32>,
}

/// Which labels a training sample carries (`label_mode` of the official code).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabelMode {
    /// 0: no supervision.
    None = 0,
    /// 1: subtask text only.
    Text = 1,
    /// 2: FAST tokens only.
    Fast = 2,
    /// 3: subtask and FAST tokens.
    Both = 3,
}

/// An evaluation prompt as the model receives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedPrompt {
    /// The rendered chat text (one `<|image_pad|>` per image, before expansion).
    pub text: String,
    /// Token ids after image pad expansion.
    pub input_ids: Vec<u32>,
    /// 1 for attended tokens (all, except vision blocks masked by the missing-view quirk).
    pub attention_mask: Vec<u8>,
}

/// A padded training sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainingSample {
    /// The rendered chat text before expansion.
    pub text: String,
    /// Token ids, truncated and padded to the maximum length.
    pub input_ids: Vec<u32>,
    /// 1 on real tokens, 0 on padding (and on quirk-masked vision blocks).
    pub attention_mask: Vec<u8>,
    /// Target ids, -100 where not supervised.
    pub labels: Vec<i64>,
    /// True from the first action token to the end of the valid tokens (suffix→prefix blocking).
    pub fast_token_mask: Vec<bool>,
    /// Which labels are present.
    pub label_mode: LabelMode,
}

/// Renders and tokenizes A1.5 prompts with a model's tokenizer and chat template.
#[derive(Debug)]
pub struct PromptBuilder {
    tokenizer: TextTokenizer,
    template: ChatTemplate,
    action_vocab: ActionVocab,
    image_pad_id: u32,
    vision_start_id: u32,
    vision_end_id: u32,
    image_tokens_per_view: usize,
    enable_thinking: Option<bool>,
}

impl PromptBuilder {
    /// Wraps a tokenizer and a template; adds the robot action tokens if they are missing.
    pub fn new(mut tokenizer: TextTokenizer, template: ChatTemplate) -> Result<Self> {
        let action_vocab = tokenizer.add_action_tokens()?;
        Ok(Self {
            image_pad_id: tokenizer.token_id(IMAGE_PAD)?,
            vision_start_id: tokenizer.token_id(VISION_START)?,
            vision_end_id: tokenizer.token_id(VISION_END)?,
            tokenizer,
            template,
            action_vocab,
            image_tokens_per_view: IMAGE_TOKENS_PER_VIEW,
            enable_thinking: None,
        })
    }

    /// Loads `tokenizer.json`, `tokenizer_config.json` and the chat template of a VLM directory.
    pub fn from_dir(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        Self::new(TextTokenizer::from_dir(dir)?, ChatTemplate::from_dir(dir)?)
    }

    /// Image tokens per view (64 for the A1.5 preprocessing).
    pub fn with_image_tokens(mut self, n: usize) -> Self {
        self.image_tokens_per_view = n;
        self
    }

    /// `enable_thinking` passed to the template (`None`: not passed, the official default).
    pub fn with_enable_thinking(mut self, enable_thinking: Option<bool>) -> Self {
        self.enable_thinking = enable_thinking;
        self
    }

    /// Replaces the template (for example with one read from another file).
    pub fn with_template(mut self, template: ChatTemplate) -> Self {
        self.template = template;
        self
    }

    /// The text tokenizer (with the action tokens).
    pub fn tokenizer(&self) -> &TextTokenizer {
        &self.tokenizer
    }

    /// The action token range.
    pub fn action_vocab(&self) -> ActionVocab {
        self.action_vocab
    }

    /// Id of `<|image_pad|>`.
    pub fn image_pad_id(&self) -> u32 {
        self.image_pad_id
    }

    /// Image tokens per view.
    pub fn image_tokens_per_view(&self) -> usize {
        self.image_tokens_per_view
    }

    fn render(&self, messages: &[Message], add_generation_prompt: bool) -> Result<String> {
        self.template.render(
            messages,
            RenderOptions {
                add_generation_prompt,
                enable_thinking: self.enable_thinking,
            },
        )
    }

    /// Tokenizes rendered text and expands each `<|image_pad|>` to the per-view token count. The
    /// text must hold exactly `num_images` pads (the official processor fails otherwise).
    pub fn tokenize_expanded(&self, text: &str, num_images: usize) -> Result<Vec<u32>> {
        if self.image_tokens_per_view > MAX_IMAGE_TOKENS {
            return Err(TokenizeError::Invalid(format!(
                "{} image tokens per view, at most {MAX_IMAGE_TOKENS} are accepted",
                self.image_tokens_per_view
            )));
        }
        let ids = self.tokenizer.encode(text)?;
        let pads = ids.iter().filter(|id| **id == self.image_pad_id).count();
        if pads != num_images {
            return Err(TokenizeError::Invalid(format!(
                "prompt holds {pads} {IMAGE_PAD} tokens for {num_images} images (does the task text contain {IMAGE_PAD}?)"
            )));
        }
        let mut out = Vec::with_capacity(ids.len() + pads * self.image_tokens_per_view);
        for id in ids {
            if id == self.image_pad_id {
                out.extend(std::iter::repeat_n(id, self.image_tokens_per_view));
            } else {
                out.push(id);
            }
        }
        Ok(out)
    }

    /// The evaluation prompt (`mode="eval"`): no padding, generation prompt added.
    pub fn eval(&self, prompt: &A15Prompt) -> Result<EncodedPrompt> {
        let messages = prompt.messages(prompt.user_text(Some(EVAL_OUTPUT))?, None);
        let text = self.render(&messages, true)?;
        let input_ids = self.tokenize_expanded(&text, prompt.num_images())?;
        let mut attention_mask = vec![1u8; input_ids.len()];
        let mut labels = vec![-100i64; input_ids.len()];
        self.mask_missing_views(&input_ids, &mut attention_mask, &mut labels, &prompt.views);
        Ok(EncodedPrompt {
            text,
            input_ids,
            attention_mask,
        })
    }

    /// A training sample (`mode="train"`), truncated and padded to `max_length` (650 officially).
    pub fn train(
        &self,
        prompt: &A15Prompt,
        targets: &TrainTargets,
        max_length: usize,
    ) -> Result<TrainingSample> {
        let is_blank = |s: &str| python_strip(s).is_empty();
        let mut action_text = String::new();
        for id in &targets.fast_ids {
            self.action_vocab.text_id(*id)?;
            action_text.push_str(&action_token(*id));
        }
        let has_fast = !action_text.is_empty();
        let subtask = targets.subtask.as_deref().filter(|s| !is_blank(s));
        let (label_mode, output, assistant) = match (subtask, has_fast) {
            (Some(sub), true) => (
                LabelMode::Both,
                Some("<SubTask, Action>"),
                Some(format!("{sub}; {action_text}")),
            ),
            (None, true) => (LabelMode::Fast, Some("<Action>"), Some(action_text)),
            (Some(sub), false) => (LabelMode::Text, Some("<SubTask>"), Some(sub.to_owned())),
            (None, false) => (LabelMode::None, None, None),
        };
        let user_text = prompt.user_text(output)?;
        let num_images = prompt.num_images();
        let text = self.render(&prompt.messages(user_text.clone(), assistant), false)?;
        let ids = self.tokenize_expanded(&text, num_images)?;
        let (input_ids, mut attention_mask) = self.pad_to(ids, max_length)?;

        let mut labels: Vec<i64> = match label_mode {
            LabelMode::None => vec![-100; input_ids.len()],
            LabelMode::Fast => {
                let cut = input_ids
                    .iter()
                    .position(|id| self.action_vocab.contains(*id))
                    .unwrap_or(input_ids.len());
                masked_labels(&input_ids, &attention_mask, cut)
            }
            LabelMode::Text | LabelMode::Both => {
                let prompt_text = self.render(&prompt.messages(user_text, None), true)?;
                let prompt_len = self.tokenize_expanded(&prompt_text, num_images)?.len();
                masked_labels(&input_ids, &attention_mask, prompt_len.min(input_ids.len()))
            }
        };
        self.mask_missing_views(&input_ids, &mut attention_mask, &mut labels, &prompt.views);
        let mut fast_token_mask = vec![false; input_ids.len()];
        if matches!(label_mode, LabelMode::Fast | LabelMode::Both) {
            if let Some(first) = input_ids
                .iter()
                .position(|id| self.action_vocab.contains(*id))
            {
                for (mask, attended) in fast_token_mask[first..]
                    .iter_mut()
                    .zip(&attention_mask[first..])
                {
                    *mask = *attended != 0;
                }
            }
        }
        Ok(TrainingSample {
            text,
            input_ids,
            attention_mask,
            labels,
            fast_token_mask,
            label_mode,
        })
    }

    /// `padding="max_length", truncation=True`: right truncation, padding on the configured side.
    fn pad_to(&self, mut ids: Vec<u32>, max_length: usize) -> Result<(Vec<u32>, Vec<u8>)> {
        ids.truncate(max_length);
        let real = ids.len();
        if real == max_length {
            return Ok((ids, vec![1; real]));
        }
        let pad = self.tokenizer.pad_token_id()?.ok_or_else(|| {
            TokenizeError::Invalid(
                "padding to max_length needs a pad_token in tokenizer_config.json".into(),
            )
        })?;
        let fill = max_length - real;
        if self.tokenizer.config().pad_left {
            let mut padded = vec![pad; fill];
            padded.extend(ids);
            let mut mask = vec![0u8; fill];
            mask.extend(std::iter::repeat_n(1u8, real));
            Ok((padded, mask))
        } else {
            ids.extend(std::iter::repeat_n(pad, fill));
            let mut mask = vec![1u8; real];
            mask.extend(std::iter::repeat_n(0u8, fill));
            Ok((ids, mask))
        }
    }

    /// The official loop over slots: for slot i without an image, the i-th vision block (by
    /// position) gets attention 0 and label -100.
    fn mask_missing_views(
        &self,
        ids: &[u32],
        attention: &mut [u8],
        labels: &mut [i64],
        views: &[bool],
    ) {
        let starts: Vec<usize> = ids
            .iter()
            .enumerate()
            .filter(|(_, t)| **t == self.vision_start_id)
            .map(|(i, _)| i)
            .collect();
        let ends: Vec<usize> = ids
            .iter()
            .enumerate()
            .filter(|(_, t)| **t == self.vision_end_id)
            .map(|(i, _)| i)
            .collect();
        let blocks = views.len().min(starts.len()).min(ends.len());
        for (i, valid) in views.iter().enumerate().take(blocks) {
            if !valid && starts[i] <= ends[i] {
                attention[starts[i]..=ends[i]]
                    .iter_mut()
                    .for_each(|m| *m = 0);
                labels[starts[i]..=ends[i]]
                    .iter_mut()
                    .for_each(|l| *l = -100);
            }
        }
    }
}

fn masked_labels(ids: &[u32], attention: &[u8], cut: usize) -> Vec<i64> {
    ids.iter()
        .zip(attention)
        .enumerate()
        .map(|(i, (id, mask))| {
            if i < cut || *mask == 0 {
                -100
            } else {
                i64::from(*id)
            }
        })
        .collect()
}
