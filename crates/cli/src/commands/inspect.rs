//! `internvla inspect DIR`: what a checkpoint holds and whether the model reads it cleanly.

use anyhow::{Context, Result};
use internvla_model::config::{LayerType, Qwen35Config};
use internvla_model::qwen35::{LoadOptions, Qwen35ForCausalLM};
use internvla_model::weights::SafetensorsStore;
use internvla_model::{Device, Error};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `inspect`.
#[derive(clap::Args)]
pub struct Args {
    /// A Hugging Face Qwen3.5 checkpoint directory (config.json + safetensors).
    pub dir: PathBuf,
}

fn human_bytes(n: usize) -> String {
    match n {
        n if n >= 1 << 30 => format!("{:.2} GiB", n as f64 / (1u64 << 30) as f64),
        n if n >= 1 << 20 => format!("{:.2} MiB", n as f64 / (1u64 << 20) as f64),
        n if n >= 1 << 10 => format!("{:.1} KiB", n as f64 / 1024.0),
        n => format!("{n} B"),
    }
}

/// Prints the summary; fails (non-zero exit) when the load report is not clean.
pub fn run(args: Args) -> Result<()> {
    let dir = &args.dir;
    let cfg = Qwen35Config::from_path(dir)?;
    let origin = dir.join("config.json").display().to_string();
    let text = cfg.text(&origin)?;
    println!("checkpoint: {}", dir.display());
    println!(
        "model_type: {}",
        cfg.model_type.as_deref().unwrap_or("(none)")
    );
    let pattern: String = text
        .layer_types
        .iter()
        .map(|t| {
            if *t == LayerType::FullAttention {
                'F'
            } else {
                'L'
            }
        })
        .collect();
    println!(
        "text: {} layers [{pattern}] (L = Gated DeltaNet, F = full attention), hidden {}, mlp {}, vocab {}, tied head: {}",
        text.num_layers(),
        text.hidden_size,
        text.intermediate_size,
        text.vocab_size,
        if text.tie_word_embeddings { "yes" } else { "no" }
    );
    println!(
        "  attention: {} q heads / {} kv heads × {}, rotary {} dims (θ {}, mrope {:?})",
        text.num_attention_heads,
        text.num_key_value_heads,
        text.head_dim,
        text.rotary_dim,
        text.rope_theta,
        text.mrope_section
    );
    println!(
        "  gated deltanet: {} key heads × {}, {} value heads × {}, conv kernel {}",
        text.linear_num_key_heads,
        text.linear_key_head_dim,
        text.linear_num_value_heads,
        text.linear_value_head_dim,
        text.conv_kernel
    );
    match &cfg.vision_config {
        Some(v) => println!(
            "vision: depth {}, hidden {}, mlp {}, {} heads, patch {}, temporal {}, merge {}, out {}",
            v.depth, v.hidden_size, v.intermediate_size, v.num_heads, v.patch_size, v.temporal_patch_size, v.spatial_merge_size, v.out_hidden_size
        ),
        None => println!("vision: none (text-only checkpoint)"),
    }
    let store = Arc::new(
        SafetensorsStore::open(dir)
            .with_context(|| format!("reading the weights of {}", dir.display()))?,
    );
    let files: Vec<String> = store
        .files()
        .iter()
        .map(|p| {
            p.file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    println!("files: {} ({})", files.len(), files.join(", "));
    let mut dtypes: BTreeMap<String, usize> = BTreeMap::new();
    for name in store.names() {
        if let Some(r) = store.record(name) {
            *dtypes.entry(r.dtype.to_string()).or_default() += 1;
        }
    }
    let dt: Vec<String> = dtypes.iter().map(|(d, n)| format!("{d} {n}")).collect();
    println!(
        "tensors: {}, {} ({})",
        store.len(),
        human_bytes(store.total_bytes()),
        dt.join(", ")
    );
    println!("load report (text model):");
    match Qwen35ForCausalLM::from_store(store, &text, &Device::Cpu, LoadOptions::default()) {
        Ok((_, report)) => {
            print!("{report}");
            println!("  status: clean");
            Ok(())
        }
        Err(Error::Load(report)) => {
            print!("{report}");
            anyhow::bail!("the checkpoint does not match the model (see the load report above)")
        }
        Err(e) => Err(e.into()),
    }
}
