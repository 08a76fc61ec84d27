//! `internvla prompt`: the A1.5 evaluation prompt of one observation, rendered by the VLM's own
//! chat template, with its token ids (JSON).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use internvla_model::tokenize::prompt::{A15Prompt, PromptBuilder, MAX_VIEWS};
use internvla_model::tokenize::state::state_bins;
use internvla_model::tokenize::template::ChatTemplate;
use serde_json::json;

use crate::io::write_output;

/// `internvla prompt ...`
#[derive(Args)]
pub struct PromptArgs {
    /// VLM directory with tokenizer.json, tokenizer_config.json and the chat template.
    #[arg(long)]
    vlm: PathBuf,
    /// Task instruction.
    #[arg(long)]
    task: String,
    /// Normalized state, comma separated (padded with zeros to --max-state-dim).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    state: Vec<f32>,
    /// Control mode written as <mode>.
    #[arg(long, default_value = "joint")]
    mode: String,
    /// Number of valid views, filling slots image0.. in order.
    #[arg(long, default_value_t = 1, conflicts_with = "view_mask")]
    views: usize,
    /// Slot validity instead of --views, e.g. 1,0,1 (a missing middle view).
    #[arg(long, value_delimiter = ',')]
    view_mask: Option<Vec<u8>>,
    /// LLM tokens per view (64 for 224x224 views resized to 256x256).
    #[arg(long, default_value_t = 64)]
    image_tokens: usize,
    /// Pass enable_thinking to the template (default: not passed, as the official code).
    #[arg(long)]
    enable_thinking: Option<bool>,
    /// Use this template file instead of the directory's.
    #[arg(long)]
    template: Option<PathBuf>,
    /// Language memory inserted after the task.
    #[arg(long)]
    language_memory: Option<String>,
    /// State padding length.
    #[arg(long, default_value_t = 32)]
    max_state_dim: usize,
    /// Write the JSON here instead of stdout.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `internvla prompt`.
pub fn run(args: PromptArgs) -> Result<()> {
    let mut builder = PromptBuilder::from_dir(&args.vlm)
        .with_context(|| {
            format!(
                "loading tokenizer and chat template from {}",
                args.vlm.display()
            )
        })?
        .with_image_tokens(args.image_tokens)
        .with_enable_thinking(args.enable_thinking);
    if let Some(path) = &args.template {
        builder = builder.with_template(
            ChatTemplate::from_file(path).with_context(|| format!("reading {}", path.display()))?,
        );
    }
    let views: Vec<bool> = match &args.view_mask {
        Some(mask) => mask.iter().map(|v| *v != 0).collect(),
        None => (0..MAX_VIEWS.max(args.views))
            .map(|i| i < args.views)
            .collect(),
    };
    let mut prompt = A15Prompt::new(args.task, args.state)
        .with_mode(args.mode)
        .with_view_mask(views)
        .with_max_state_dim(args.max_state_dim);
    if let Some(memory) = args.language_memory {
        prompt = prompt.with_language_memory(memory);
    }
    let encoded = builder.eval(&prompt)?;
    let report = json!({
        "text": encoded.text,
        "input_ids": encoded.input_ids,
        "attention_mask": encoded.attention_mask,
        "num_tokens": encoded.input_ids.len(),
        "state_bins": state_bins(&prompt.state, prompt.max_state_dim)?,
        "image_pad_id": builder.image_pad_id(),
        "image_tokens_per_view": builder.image_tokens_per_view(),
        "action_token_base": builder.action_vocab().base_len,
    });
    write_output(args.out.as_deref(), &(report.to_string() + "\n"))
}
