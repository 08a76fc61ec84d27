//! Where a policy's model parts come from: the weights ([`PolicyWeights`]: one safetensors file,
//! or seeded random tensors at any shape for benchmarks) and the VLM asset directory
//! ([`VlmAssets`]: Qwen3.5 `config.json`, `tokenizer.json`, chat template,
//! `preprocessor_config.json`).

use crate::config::Qwen35Config;
use crate::vision::PreprocessorConfig;
use crate::weights::{SafetensorsStore, TensorRecord, WeightDTypePolicy, WeightLoader};
use crate::{Device, Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The weights of a policy.
#[derive(Clone)]
pub enum PolicyWeights {
    /// A memory-mapped checkpoint (`model.safetensors`, single or sharded).
    Checkpoint(Arc<SafetensorsStore>),
    /// Every tensor drawn at random, seeded by this seed and the tensor's name (synthetic models
    /// at real shapes; see [`crate::weights::synthetic`]).
    Random {
        /// The seed.
        seed: u64,
    },
}

impl std::fmt::Debug for PolicyWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PolicyWeights::Checkpoint(store) => {
                write!(
                    f,
                    "Checkpoint({} tensors in {:?})",
                    store.len(),
                    store.files()
                )
            }
            PolicyWeights::Random { seed } => write!(f, "Random {{ seed: {seed} }}"),
        }
    }
}

impl PolicyWeights {
    /// Memory-maps a safetensors file (or a directory of shards).
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        Ok(PolicyWeights::Checkpoint(Arc::new(SafetensorsStore::open(
            path,
        )?)))
    }

    /// The stored tensors by name (empty for random weights).
    pub fn records(&self) -> Vec<(&str, &TensorRecord)> {
        match self {
            PolicyWeights::Checkpoint(store) => store
                .names()
                .filter_map(|n| store.record(n).map(|r| (n, r)))
                .collect(),
            PolicyWeights::Random { .. } => Vec::new(),
        }
    }

    pub(crate) fn loader(&self, device: Device, dtype: WeightDTypePolicy) -> WeightLoader {
        match self {
            PolicyWeights::Checkpoint(store) => WeightLoader::new(store.clone(), device, dtype),
            PolicyWeights::Random { seed } => WeightLoader::random(*seed, device, dtype),
        }
    }
}

/// The VLM asset directory and its parsed `config.json`.
#[derive(Clone, Debug)]
pub struct VlmAssets {
    dir: PathBuf,
    config: Qwen35Config,
    preprocessor: Option<PreprocessorConfig>,
}

impl VlmAssets {
    /// Reads `dir/config.json`; refuses a text-only Qwen3.5 (A1.5 needs the vision tower).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        Self::with_config(dir, Qwen35Config::from_path(dir)?)
    }

    /// The assets of `dir` with a config given in code (synthetic models at other shapes).
    pub fn with_config(dir: impl AsRef<Path>, config: Qwen35Config) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        if config.vision_config.is_none() {
            return Err(Error::Config {
                path: dir.join("config.json").display().to_string(),
                msg:
                    "the VLM config.json has no vision_config: A1.5 needs the Qwen3.5 vision tower"
                        .into(),
            });
        }
        Ok(VlmAssets {
            dir,
            config,
            preprocessor: None,
        })
    }

    /// The same assets with an image processor config given in code instead of the directory's
    /// `preprocessor_config.json`.
    pub fn with_preprocessor(mut self, preprocessor: PreprocessorConfig) -> Self {
        self.preprocessor = Some(preprocessor);
        self
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The Qwen3.5 config.
    pub fn config(&self) -> &Qwen35Config {
        &self.config
    }

    /// The image processor config: the one given, else `dir/preprocessor_config.json`.
    pub(crate) fn preprocessor(&self) -> crate::vision::VisionResult<PreprocessorConfig> {
        match &self.preprocessor {
            Some(p) => Ok(p.clone()),
            None => PreprocessorConfig::from_file(self.dir.join("preprocessor_config.json")),
        }
    }

    /// `dir/config.json` as text for error messages.
    pub(crate) fn origin(&self) -> String {
        self.dir.join("config.json").display().to_string()
    }
}
