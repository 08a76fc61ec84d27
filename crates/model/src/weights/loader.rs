//! [`WeightLoader`] hands out tensors by checkpoint name through [`WeightHandle`]s and records
//! every mismatch; [`WeightLoader::finish`] turns the record into a [`LoadReport`]. A mismatch
//! never stops loading half-way: the model gets a placeholder of the expected shape that holds no
//! data (whatever its size) and fails any op that reads it, so construction goes on, the report
//! lists all problems together, and nothing is ever computed from a weight that was not loaded.

use super::report::LoadReport;
use super::store::SafetensorsStore;
use crate::{Device, Error, Result, Tensor};
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

/// How float weights are kept in memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum WeightDTypePolicy {
    /// Every float tensor widened to f32 once at load (the reference mode).
    #[default]
    F32,
    /// Matrices stored as bf16 stay bf16 (widened inside GEMM); vectors become f32.
    KeepBf16Matrices,
    /// The fast mode: matrices stored bf16 (f32 ones rounded) and Linear products computed in
    /// bf16 with f32 accumulation (AMX-BF16, AVX-512-BF16 or portable kernels); vectors, norms,
    /// softmax, the delta-rule state and the sampler stay f32.
    Bf16Fast,
}

impl WeightDTypePolicy {
    /// Whether matrices are kept in bf16 when the checkpoint stores them so.
    fn keeps_bf16_matrices(self) -> bool {
        matches!(
            self,
            WeightDTypePolicy::KeepBf16Matrices | WeightDTypePolicy::Bf16Fast
        )
    }
}

#[derive(Default)]
struct Record {
    used: BTreeSet<String>,
    report: LoadReport,
}

/// Reads tensors from a [`SafetensorsStore`] for one model and keeps the load report.
pub struct WeightLoader {
    store: Arc<SafetensorsStore>,
    device: Device,
    policy: WeightDTypePolicy,
    record: Mutex<Record>,
    /// When set, every float tensor is drawn at random with this seed instead of read.
    random_seed: Option<u64>,
}

impl WeightLoader {
    /// A loader over `store` placing tensors on `device`.
    pub fn new(store: Arc<SafetensorsStore>, device: Device, policy: WeightDTypePolicy) -> Self {
        WeightLoader {
            store,
            device,
            policy,
            record: Mutex::new(Record::default()),
            random_seed: None,
        }
    }

    /// A loader that draws every requested float tensor at random (seeded by `seed` and the
    /// tensor's name) instead of reading a checkpoint: see [`super::synthetic`].
    pub fn random(seed: u64, device: Device, policy: WeightDTypePolicy) -> Self {
        let store = SafetensorsStore::empty();
        WeightLoader {
            store: Arc::new(store),
            device,
            policy,
            record: Mutex::new(Record::default()),
            random_seed: Some(seed),
        }
    }

    /// The root handle (empty prefix).
    pub fn root(&self) -> WeightHandle<'_> {
        WeightHandle {
            loader: self,
            prefix: String::new(),
        }
    }

    /// The store read from.
    pub fn store(&self) -> &SafetensorsStore {
        &self.store
    }

    fn with_record<T>(&self, f: impl FnOnce(&mut Record) -> T) -> T {
        // A poisoned lock only means another thread panicked mid-record; the data is still usable.
        let mut guard = self.record.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut guard)
    }

    /// The report: every checkpoint tensor nobody asked for is unexpected unless it matches an
    /// allow-list pattern (`prefix.*` or an exact name).
    pub fn finish(&self, allow_unused: &[&str]) -> LoadReport {
        self.with_record(|r| {
            let mut rep = r.report.clone();
            for name in self.store.names() {
                if r.used.contains(name) {
                    continue;
                }
                if allow_unused.iter().any(|p| pattern_matches(p, name)) {
                    rep.ignored.push(name.to_string());
                } else {
                    rep.unexpected.push(name.to_string());
                }
            }
            rep.loaded = r.used.len();
            rep
        })
    }

    /// [`WeightLoader::finish`], failing with [`Error::Load`] unless the report is clean.
    pub fn finish_strict(&self, allow_unused: &[&str]) -> Result<LoadReport> {
        let rep = self.finish(allow_unused);
        if rep.is_clean() {
            Ok(rep)
        } else {
            Err(Error::Load(Box::new(rep)))
        }
    }
}

fn pattern_matches(pattern: &str, name: &str) -> bool {
    match pattern.strip_suffix('*') {
        Some(prefix) => name.starts_with(prefix),
        None => pattern == name,
    }
}

/// A position in the checkpoint's module tree: `handle.pp("layers").pp("3").get("q_proj.weight")`
/// reads `<prefix>.layers.3.q_proj.weight`.
#[derive(Clone)]
pub struct WeightHandle<'a> {
    loader: &'a WeightLoader,
    prefix: String,
}

impl<'a> WeightHandle<'a> {
    /// The handle one level down.
    pub fn pp(&self, name: impl std::fmt::Display) -> WeightHandle<'a> {
        WeightHandle {
            loader: self.loader,
            prefix: self.path(&name.to_string()),
        }
    }

    /// The full checkpoint name of `name` under this handle.
    pub fn path(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// How this loader keeps float weights.
    pub fn dtype_policy(&self) -> WeightDTypePolicy {
        self.loader.policy
    }

    /// The device tensors are placed on.
    pub fn device(&self) -> Device {
        self.loader.device
    }

    /// A float weight of the given shape (kept bf16 for matrices under
    /// [`WeightDTypePolicy::KeepBf16Matrices`]). Problems are recorded, and a data-less
    /// placeholder of the expected shape is returned so loading can continue (any op that reads
    /// it fails with [`Error::AbsentWeight`]).
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let keep_bf16 = self.loader.policy.keeps_bf16_matrices() && shape.len() == 2;
        self.get_impl(&[name], shape, keep_bf16)
    }

    /// A float weight always widened to f32 (norm weights, biases, small parameters).
    pub fn get_f32(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        self.get_impl(&[name], shape, false)
    }

    /// The first of several alternative names that exists (e.g. a tied embedding saved as
    /// `lm_head.weight` or `embed_tokens.weight`); recorded as missing under the first name.
    pub fn get_alias(&self, names: &[&str], shape: &[usize]) -> Result<Tensor> {
        let keep_bf16 = self.loader.policy.keeps_bf16_matrices() && shape.len() == 2;
        self.get_impl(names, shape, keep_bf16)
    }

    fn get_impl(&self, names: &[&str], shape: &[usize], keep_bf16: bool) -> Result<Tensor> {
        let store = &self.loader.store;
        let device = self.loader.device;
        if let Some(seed) = self.loader.random_seed {
            let full = self.path(names.first().copied().unwrap_or_default());
            let data = super::synthetic::draw(seed, &full, shape);
            self.loader.with_record(|r| r.used.insert(full));
            let t = Tensor::from_f32(data, shape.to_vec(), &device)?;
            return if keep_bf16 {
                t.to_dtype(crate::DType::BF16)
            } else {
                Ok(t)
            };
        }
        let found = names
            .iter()
            .map(|n| self.path(n))
            .find(|p| store.record(p).is_some());
        let Some(full) = found else {
            let full = self.path(names.first().copied().unwrap_or_default());
            self.loader
                .with_record(|r| r.report.missing.push((full.clone(), shape.to_vec())));
            return Ok(absent(&full, shape, device));
        };
        let rec = store
            .record(&full)
            .cloned()
            .ok_or_else(|| Error::Msg(format!("tensor {full} vanished")))?;
        let problem = self.loader.with_record(|r| {
            r.used.insert(full.clone());
            if !rec.dtype.is_float() {
                r.report.wrong_dtype.push((
                    full.clone(),
                    "a float type (F32, BF16, F16)".into(),
                    rec.dtype.to_string(),
                ));
                true
            } else if rec.shape != shape {
                r.report
                    .mis_shaped
                    .push((full.clone(), shape.to_vec(), rec.shape.clone()));
                true
            } else {
                false
            }
        });
        if problem {
            return Ok(absent(&full, shape, device));
        }
        store.load(&full, &device, keep_bf16)
    }
}

/// The placeholder of a weight that is not loaded (f32, as a loaded float weight is by default).
fn absent(name: &str, shape: &[usize], device: Device) -> Tensor {
    Tensor::absent_weight(name, shape.to_vec(), crate::DType::F32, device)
}
