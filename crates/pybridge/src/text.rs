//! The model's building blocks from Python, for validation against transformers and for the
//! trainer: `Qwen35` (logits of any Qwen3.5 checkpoint, with images), `PromptBuilder` (the A1.5
//! prompt and its ids), `state_bins`, and `FastTokenizer` (encode, decode, fit, save).

use crate::arrays::{float_array, rgb_image, to_numpy_f32, token_ids};
use crate::errors::{model, raise, tokenize, vision, Kind};
use internvla_model::config::Qwen35Config;
use internvla_model::qwen35::{LoadOptions, Qwen35ForCausalLM};
use internvla_model::tokenize::fast::{self, DecodeMode, FitOptions};
use internvla_model::tokenize::prompt::{A15Prompt, PromptBuilder as RsPromptBuilder, MAX_VIEWS};
use internvla_model::vision::{
    expand_image_pads, Preprocessor, PreprocessorConfig, Qwen35Vlm, RgbImage,
};
use internvla_model::{Device, Tensor};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

enum Lm {
    Text(Box<Qwen35ForCausalLM>),
    /// The VLM and its image processor (None when the checkpoint has no
    /// `preprocessor_config.json`: text-only prompts still run).
    Vision(Box<Qwen35Vlm>, Option<Preprocessor>),
}

/// A Hugging Face Qwen3.5 checkpoint (`Qwen3_5ForCausalLM`, or `…ForConditionalGeneration`
/// with its vision tower) in f32, for logits.
#[pyclass(frozen, module = "internvla")]
pub struct Qwen35 {
    lm: Lm,
}

fn logits_array<'py>(py: Python<'py>, logits: &Tensor) -> PyResult<Bound<'py, PyAny>> {
    let data = logits.to_vec_f32().map_err(model)?;
    to_numpy_f32(py, data, logits.dims())
}

#[pymethods]
impl Qwen35 {
    /// Loads `dir` (config.json + safetensors, single or sharded), strictly: a tensor that is
    /// missing, unexpected or mis-shaped fails with the whole load report.
    #[staticmethod]
    fn load(py: Python<'_>, dir: PathBuf) -> PyResult<Qwen35> {
        let lm = py.detach(|| -> PyResult<Lm> {
            let cfg = Qwen35Config::from_path(&dir).map_err(model)?;
            if cfg.vision_config.is_none() {
                let (lm, _) =
                    Qwen35ForCausalLM::from_dir(&dir, &Device::Cpu, LoadOptions::default())
                        .map_err(model)?;
                return Ok(Lm::Text(Box::new(lm)));
            }
            let (vlm, _) =
                Qwen35Vlm::from_dir(&dir, &Device::Cpu, LoadOptions::default()).map_err(model)?;
            let path = dir.join("preprocessor_config.json");
            let preprocessor = if path.is_file() {
                let config = PreprocessorConfig::from_file(&path).map_err(vision)?;
                Some(Preprocessor::new(config).map_err(vision)?)
            } else {
                None
            };
            Ok(Lm::Vision(Box::new(vlm), preprocessor))
        })?;
        Ok(Qwen35 { lm })
    }

    /// Logits [L, vocab] for token ids. With `images` (uint8 [H, W, 3] arrays, in prompt order),
    /// each `<|image_pad|>` in `ids` is one image, expanded to its token count; the images go
    /// through the checkpoint's processor (torchvision float path).
    #[pyo3(signature = (ids, images=None))]
    fn logits<'py>(
        &self,
        py: Python<'py>,
        ids: &Bound<'py, PyAny>,
        images: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let ids = token_ids(ids, "ids")?;
        let frames = match images {
            Some(list) => list
                .try_iter()
                .map_err(|_| {
                    raise(
                        Kind::InputType,
                        "images must be a list of uint8 [H, W, 3] arrays",
                    )
                })?
                .enumerate()
                .map(|(i, img)| {
                    let img = img?;
                    let (h, w, data) = rgb_image(&img, &format!("images[{i}]"))?;
                    RgbImage::new(format!("image {i}"), h, w, data).map_err(vision)
                })
                .collect::<PyResult<Vec<_>>>()?,
            None => Vec::new(),
        };
        let logits = py.detach(|| -> PyResult<Tensor> {
            match &self.lm {
                Lm::Text(lm) => {
                    if !frames.is_empty() {
                        return Err(raise(Kind::Input, "images given to a text-only checkpoint"));
                    }
                    lm.forward_ids(&ids, None, None).map_err(model)
                }
                Lm::Vision(vlm, preprocessor) => {
                    if frames.is_empty() {
                        return Ok(vlm.prefill(&ids, &[], None, None).map_err(model)?.logits);
                    }
                    let Some(preprocessor) = preprocessor else {
                        return Err(raise(
                            Kind::NotFound,
                            "images need the checkpoint's preprocessor_config.json, which it lacks",
                        ));
                    };
                    let patches = frames
                        .iter()
                        .map(|f| preprocessor.preprocess_float(&f.to_float()))
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(vision)?;
                    let ids = expand_image_pads(
                        &ids,
                        vlm.tokens.image_pad,
                        &vlm.tokens_per_image(&patches),
                    )
                    .map_err(vision)?;
                    Ok(vlm
                        .prefill(&ids, &patches, None, None)
                        .map_err(model)?
                        .logits)
                }
            }
        })?;
        logits_array(py, &logits)
    }
}

/// The A1.5 prompt of one observation, rendered by the model's own chat template.
#[pyclass(frozen, module = "internvla")]
pub struct PromptBuilder {
    inner: RsPromptBuilder,
}

#[pymethods]
impl PromptBuilder {
    /// Tokenizer and chat template from a VLM asset directory; `image_tokens` per view (64 for
    /// a 224² view of the released policies).
    #[staticmethod]
    #[pyo3(signature = (vlm_dir, image_tokens=64))]
    fn load(vlm_dir: PathBuf, image_tokens: usize) -> PyResult<PromptBuilder> {
        let inner = RsPromptBuilder::from_dir(&vlm_dir)
            .map_err(tokenize)?
            .with_image_tokens(image_tokens);
        Ok(PromptBuilder { inner })
    }

    /// {"text": the rendered chat text, "ids": token ids with image pads expanded,
    /// "attention_mask"} for a task, a normalized state (padded to 32), a control mode and the
    /// number of views.
    #[pyo3(signature = (task, state, mode="joint", views=1))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        task: &str,
        state: &Bound<'py, PyAny>,
        mode: &str,
        views: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mode: internvla_model::policy::ControlMode = mode.parse().map_err(model)?;
        if views == 0 || views > MAX_VIEWS {
            return Err(raise(
                Kind::Input,
                format!("views must be 1..={MAX_VIEWS}, got {views}"),
            ));
        }
        let (_, state) = float_array(state, "state", 1)?;
        let prompt = A15Prompt::new(task, state)
            .with_mode(mode.as_str())
            .with_views(views);
        let encoded = self.inner.eval(&prompt).map_err(tokenize)?;
        let out = PyDict::new(py);
        out.set_item("text", encoded.text)?;
        out.set_item("ids", encoded.input_ids)?;
        out.set_item("attention_mask", encoded.attention_mask)?;
        Ok(out)
    }
}

/// The 256-bin indices of a normalized state (zero-padded to `max_state_dim`), as the prompt
/// prints them.
#[pyfunction]
#[pyo3(signature = (state, max_state_dim=32))]
pub fn state_bins(state: &Bound<'_, PyAny>, max_state_dim: usize) -> PyResult<Vec<i32>> {
    let (_, state) = float_array(state, "state", 1)?;
    internvla_model::tokenize::state::state_bins(&state, max_state_dim).map_err(tokenize)
}

/// FAST action tokens: DCT per dimension, scale and round, byte-level BPE.
#[pyclass(frozen, module = "internvla")]
pub struct FastTokenizer {
    inner: fast::FastTokenizer,
}

fn chunk_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<f64>, usize, usize)> {
    let (shape, values) = float_array(obj, what, 2)?;
    Ok((
        values.into_iter().map(f64::from).collect(),
        shape[0],
        shape[1],
    ))
}

#[pymethods]
impl FastTokenizer {
    /// A saved FAST tokenizer directory (tokenizer.json + processor_config.json).
    #[staticmethod]
    fn load(dir: PathBuf) -> PyResult<FastTokenizer> {
        Ok(FastTokenizer {
            inner: fast::FastTokenizer::from_dir(&dir).map_err(tokenize)?,
        })
    }

    /// Trains a tokenizer on action chunks (each a float [horizon, dim] array); returns the
    /// tokenizer and a report dict (min_token, max_token, chunks, warning).
    #[staticmethod]
    #[pyo3(signature = (chunks, *, scale=10.0, vocab_size=1024))]
    fn fit<'py>(
        py: Python<'py>,
        chunks: &Bound<'py, PyList>,
        scale: f64,
        vocab_size: usize,
    ) -> PyResult<(FastTokenizer, Bound<'py, PyDict>)> {
        let owned = chunks
            .iter()
            .enumerate()
            .map(|(i, c)| chunk_arg(&c, &format!("chunks[{i}]")))
            .collect::<PyResult<Vec<_>>>()?;
        let views: Vec<(&[f64], usize, usize)> = owned
            .iter()
            .map(|(v, h, d)| (v.as_slice(), *h, *d))
            .collect();
        let (inner, report) = py
            .detach(|| fast::fit(&views, FitOptions { scale, vocab_size }))
            .map_err(tokenize)?;
        let out = PyDict::new(py);
        out.set_item("min_token", report.min_token)?;
        out.set_item("max_token", report.max_token)?;
        out.set_item("chunks", report.chunks)?;
        out.set_item("warning", report.warning)?;
        Ok((FastTokenizer { inner }, out))
    }

    /// Token ids of one chunk [horizon, dim].
    fn encode(&self, actions: &Bound<'_, PyAny>) -> PyResult<Vec<u32>> {
        let (values, horizon, dim) = chunk_arg(actions, "actions")?;
        self.inner.encode(&values, horizon, dim).map_err(tokenize)
    }

    /// The chunk [horizon, dim] (float32) of token ids; `mode` "official" (zeros on any
    /// failure, as the reference), "relaxed" (pad or truncate) or "strict" (raise).
    #[pyo3(signature = (ids, horizon, dim, mode="official"))]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        ids: &Bound<'py, PyAny>,
        horizon: usize,
        dim: usize,
        mode: &str,
    ) -> PyResult<Bound<'py, PyAny>> {
        let ids = token_ids(ids, "ids")?;
        let mode: DecodeMode = mode.parse().map_err(tokenize)?;
        let decoded = self
            .inner
            .decode(&ids, horizon, dim, mode)
            .map_err(tokenize)?;
        let values = decoded.actions.iter().map(|&v| v as f32).collect();
        to_numpy_f32(py, values, &[horizon, dim])
    }

    /// Writes tokenizer.json, tokenizer_config.json and processor_config.json into `dir`.
    fn save(&self, dir: PathBuf) -> PyResult<()> {
        self.inner.save(&dir).map_err(tokenize)
    }

    /// Size of the BPE vocabulary.
    #[getter]
    fn vocab_size(&self) -> usize {
        self.inner.vocab_size()
    }
}
