//! `internvla logits`: logits of any Hugging Face Qwen3.5 checkpoint for given token ids, with
//! optional greedy decode steps from the cache, written as .npy or .safetensors so they can be
//! diffed against transformers. With `--image` (repeatable) the checkpoint is read as a
//! `Qwen3_5ForConditionalGeneration`: each run of `<|image_pad|>` ids in `--ids` is one image
//! (a single pad is expanded to the image's token count), the images go through the Qwen image
//! processor and the vision tower, and decoding continues at `past_len + rope_delta`.

use crate::images::{self, ImageOptions, ResizeArg};
use crate::io::{write_arrays, Array};
use anyhow::{bail, Context, Result};
use internvla_model::qwen35::{LoadOptions, Qwen35ForCausalLM, TextModelOptions};
use internvla_model::vision::{expand_image_pads, Qwen35Vlm};
use internvla_model::weights::WeightDTypePolicy;
use internvla_model::{DeltaRuleMode, Device};
use std::path::PathBuf;

/// How the weights are held in memory.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum WeightsArg {
    /// Everything widened to f32 (the reference mode).
    F32,
    /// bf16-stored matrices stay bf16 (f32 compute).
    Bf16,
    /// The fast mode: bf16 weights and Linear products (AMX-BF16 / AVX-512-BF16), f32 sums.
    #[value(name = "bf16-fast")]
    Bf16Fast,
}

/// Arguments of `logits`.
#[derive(clap::Args)]
pub struct Args {
    /// Checkpoint directory (config.json + safetensors, single or sharded).
    #[arg(long)]
    pub model: PathBuf,
    /// Prompt token ids, comma separated (e.g. 1,2,3).
    #[arg(long)]
    pub ids: String,
    /// Greedy decode steps after the prompt; step j feeds the argmax of the previous row.
    #[arg(long, default_value_t = 0)]
    pub decode: usize,
    /// Output file: .safetensors (logits [L+N, V] f32, ids [L+N] i64) or .npy (logits only).
    #[arg(long)]
    pub out: PathBuf,
    /// cpu, or wgpu[:N].
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Weight storage.
    #[arg(long, value_enum, default_value = "f32")]
    pub weights: WeightsArg,
    /// Evaluate Gated DeltaNet token by token instead of in 64-token chunks.
    #[arg(long)]
    pub recurrent: bool,
    /// An image file (JPEG/PNG) for the next `<|image_pad|>` run of --ids; repeat in prompt order.
    #[arg(long = "image")]
    pub images: Vec<PathBuf>,
    /// Bicubic resize kernel: `float` = transformers' torchvision processor on pixels/255 with
    /// do_rescale=False (the official chain), `pil` = its PIL processor on uint8.
    #[arg(long, value_enum, default_value = "float")]
    pub image_resize: ResizeArg,
    /// Resize-with-pad each image to this square side first (224 for InternVLA-A1.5).
    #[arg(long)]
    pub pad_to: Option<usize>,
    /// preprocessor_config.json (default: the one in --model).
    #[arg(long)]
    pub preprocessor: Option<PathBuf>,
}

/// Parses "1,2,3" (spaces allowed) into ids.
pub fn parse_ids(s: &str) -> Result<Vec<u32>> {
    let ids: Vec<u32> = crate::io::parse_comma_list(s, |t| {
        format!("token id '{t}' is not a non-negative integer")
    })?;
    if ids.is_empty() {
        bail!("--ids is empty: give at least one token id");
    }
    Ok(ids)
}

fn check_vocab(ids: &[u32], vocab: usize) -> Result<()> {
    if let Some(bad) = ids.iter().find(|&&i| i as usize >= vocab) {
        bail!("token id {bad} is out of range: the model's vocab size is {vocab}");
    }
    Ok(())
}

fn argmax(row: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate() {
        if v > row[best] {
            best = i;
        }
    }
    best as u32
}

/// Runs the prompt and the decode steps and writes the output.
pub fn run(args: Args) -> Result<()> {
    let ids = parse_ids(&args.ids)?;
    let device = Device::parse(&args.device)?;
    let options = LoadOptions {
        dtype: match args.weights {
            WeightsArg::F32 => WeightDTypePolicy::F32,
            WeightsArg::Bf16 => WeightDTypePolicy::KeepBf16Matrices,
            WeightsArg::Bf16Fast => WeightDTypePolicy::Bf16Fast,
        },
        text: TextModelOptions {
            delta_rule: if args.recurrent {
                DeltaRuleMode::Recurrent
            } else {
                DeltaRuleMode::Chunked(64)
            },
            ..Default::default()
        },
    };
    // Text-only checkpoints and prompts go through the causal LM; with images, the VLM.
    let (text_lm, vlm);
    let mut extra: Vec<(&str, Vec<i64>, Vec<usize>)> = Vec::new();
    let (lm, ids, mut cache, prefill) = if args.images.is_empty() {
        text_lm = Qwen35ForCausalLM::from_dir(&args.model, &device, options)
            .with_context(|| format!("loading {}", args.model.display()))?
            .0;
        check_vocab(&ids, text_lm.model.config().vocab_size)?;
        let mut cache = text_lm.model.new_cache();
        let prefill = text_lm.forward_ids(&ids, Some(&mut cache), None)?;
        (&text_lm, ids, cache, prefill)
    } else {
        vlm = Qwen35Vlm::from_dir(&args.model, &device, options)
            .with_context(|| format!("loading {}", args.model.display()))?
            .0;
        let opts = ImageOptions {
            paths: &args.images,
            preprocessor: args.preprocessor.as_deref(),
            resize: args.image_resize,
            pad_to: args.pad_to,
        };
        let patches = images::load(&args.model, vlm.visual.config(), &opts)?;
        let ids = expand_image_pads(&ids, vlm.tokens.image_pad, &vlm.tokens_per_image(&patches))
            .context("laying out the image placeholders of --ids")?;
        check_vocab(&ids, vlm.lm.model.config().vocab_size)?;
        let mut cache = vlm.lm.model.new_cache();
        let out = vlm.prefill(&ids, &patches, Some(&mut cache), None)?;
        extra.push((
            "rope_positions",
            out.rope.positions.concat(),
            vec![3, ids.len()],
        ));
        extra.push(("rope_delta", vec![out.rope.rope_delta], vec![1]));
        extra.push((
            "image_grid_thw",
            patches
                .iter()
                .flat_map(|p| p.grid_thw.map(|v| v as i64))
                .collect(),
            vec![patches.len(), 3],
        ));
        (&vlm.lm, ids, cache, out.logits)
    };
    let vocab = lm.model.config().vocab_size;
    let mut logits = prefill.to_vec_f32()?;
    let mut all_ids: Vec<u32> = ids.clone();
    for _ in 0..args.decode {
        let last = &logits[logits.len() - vocab..];
        let next = argmax(last);
        all_ids.push(next);
        let step = lm.forward_ids(&[next], Some(&mut cache), None)?;
        logits.extend(step.to_vec_f32()?);
    }
    let rows = all_ids.len();
    let ids_i64: Vec<i64> = all_ids.iter().map(|&i| i as i64).collect();
    let mut arrays = vec![
        ("logits", Array::F32(&logits, vec![rows, vocab])),
        ("ids", Array::I64(&ids_i64, vec![rows])),
    ];
    arrays.extend(extra.iter().map(|(n, v, s)| (*n, Array::I64(v, s.clone()))));
    write_arrays(&args.out, "logits", &arrays)?;
    eprintln!(
        "wrote {} rows × {} logits ({} prompt + {} decoded) to {}",
        rows,
        vocab,
        ids.len(),
        args.decode,
        args.out.display()
    );
    Ok(())
}
