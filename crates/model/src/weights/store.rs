//! Memory-mapped safetensors files. Headers are checked before anything is read, so a truncated
//! file or a header longer than the file gives an error naming the file and the sizes.

use crate::{Device, Error, Result, Tensor};
use half::{bf16, f16};
use memmap2::Mmap;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The element type a tensor has on disk.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StoredDType {
    /// 32-bit float.
    F32,
    /// 16-bit float.
    F16,
    /// bfloat16.
    BF16,
    /// 64-bit integer.
    I64,
    /// Anything else (kept by name for the report).
    Other(String),
}

impl std::fmt::Display for StoredDType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StoredDType::F32 => f.write_str("F32"),
            StoredDType::F16 => f.write_str("F16"),
            StoredDType::BF16 => f.write_str("BF16"),
            StoredDType::I64 => f.write_str("I64"),
            StoredDType::Other(s) => f.write_str(s),
        }
    }
}

impl StoredDType {
    fn from_safetensors(d: safetensors::Dtype) -> Self {
        match d {
            safetensors::Dtype::F32 => StoredDType::F32,
            safetensors::Dtype::F16 => StoredDType::F16,
            safetensors::Dtype::BF16 => StoredDType::BF16,
            safetensors::Dtype::I64 => StoredDType::I64,
            other => StoredDType::Other(format!("{other:?}")),
        }
    }
    /// True for the float types a weight may be stored in.
    pub(crate) fn is_float(&self) -> bool {
        matches!(
            self,
            StoredDType::F32 | StoredDType::F16 | StoredDType::BF16
        )
    }
    /// Bytes per element, when known.
    pub fn size(&self) -> Option<usize> {
        match self {
            StoredDType::F32 => Some(4),
            StoredDType::F16 | StoredDType::BF16 => Some(2),
            StoredDType::I64 => Some(8),
            StoredDType::Other(_) => None,
        }
    }
}

/// Names the tensor whose data runs past the end of a file whose header promised more bytes.
fn truncation_message(header: &[u8], data_len: usize) -> String {
    let parsed: Option<serde_json::Map<String, serde_json::Value>> =
        serde_json::from_slice(header).ok();
    let overrun = parsed.and_then(|m| {
        m.iter()
            .filter_map(|(name, v)| {
                Some((
                    name.clone(),
                    v.get("data_offsets")?.get(1)?.as_u64()? as usize,
                ))
            })
            .filter(|(_, end)| *end > data_len)
            .min_by_key(|(_, end)| *end)
    });
    match overrun {
        Some((name, end)) => format!("truncated file: tensor {name} ends at data byte {end} but the file holds only {data_len} data bytes"),
        None => format!("truncated file: the header describes more data than the {data_len} bytes present"),
    }
}

/// Where one tensor lives.
#[derive(Clone, Debug)]
pub struct TensorRecord {
    /// Index into the store's files.
    file: usize,
    /// On-disk element type.
    pub dtype: StoredDType,
    /// Shape.
    pub shape: Vec<usize>,
    start: usize,
    end: usize,
}

struct MappedFile {
    path: PathBuf,
    mmap: Mmap,
    data_start: usize,
    metadata: HashMap<String, String>,
}

/// One or more memory-mapped safetensors files seen as one name → tensor map.
pub struct SafetensorsStore {
    files: Vec<MappedFile>,
    tensors: BTreeMap<String, TensorRecord>,
}

#[derive(serde::Deserialize)]
struct ShardIndex {
    weight_map: BTreeMap<String, String>,
}

impl SafetensorsStore {
    /// Opens a `.safetensors` file, or a directory holding `model.safetensors`, a
    /// `model.safetensors.index.json` with its shards, or otherwise every `*.safetensors` in it.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let files = if path.is_dir() {
            let index = path.join("model.safetensors.index.json");
            let single = path.join("model.safetensors");
            if index.is_file() {
                let text = std::fs::read_to_string(&index).map_err(|e| Error::io(&index, e))?;
                let idx: ShardIndex =
                    serde_json::from_str(&text).map_err(|e| Error::Safetensors {
                        path: index.display().to_string(),
                        msg: format!("not a shard index ({e})"),
                    })?;
                let mut shards: Vec<String> = idx.weight_map.values().cloned().collect();
                shards.sort();
                shards.dedup();
                shards.into_iter().map(|s| path.join(s)).collect()
            } else if single.is_file() {
                vec![single]
            } else {
                let mut v: Vec<PathBuf> = std::fs::read_dir(path)
                    .map_err(|e| Error::io(path, e))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
                    .collect();
                v.sort();
                if v.is_empty() {
                    return Err(Error::Safetensors {
                        path: path.display().to_string(),
                        msg: "no *.safetensors file in this directory".into(),
                    });
                }
                v
            }
        } else {
            vec![path.to_path_buf()]
        };
        let mut store = SafetensorsStore {
            files: Vec::new(),
            tensors: BTreeMap::new(),
        };
        for f in files {
            store.add_file(&f)?;
        }
        Ok(store)
    }

    /// A store with no tensors.
    pub fn empty() -> Self {
        SafetensorsStore {
            files: Vec::new(),
            tensors: BTreeMap::new(),
        }
    }

    fn add_file(&mut self, path: &Path) -> Result<()> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // SAFETY: the file is opened read-only and never written through this map; a concurrent
        // truncation by another process is outside what we can guard against (as for any mmap).
        let mmap = unsafe { Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
        let err = |msg: String| Error::Safetensors {
            path: path.display().to_string(),
            msg,
        };
        let len = mmap.len();
        if len < 8 {
            return Err(err(format!("file is {len} bytes, shorter than the 8-byte header length (truncated or not safetensors)")));
        }
        let mut n = [0u8; 8];
        n.copy_from_slice(&mmap[..8]);
        let header_len = u64::from_le_bytes(n);
        if header_len > (len - 8) as u64 {
            return Err(err(format!("header claims {header_len} bytes but the file has only {} after the length prefix (truncated or not safetensors)", len - 8)));
        }
        let data_start = 8 + header_len as usize;
        let data_len = len - data_start;
        let (_, meta) = match safetensors::SafeTensors::read_metadata(&mmap[..]) {
            Ok(m) => m,
            Err(safetensors::SafeTensorError::MetadataIncompleteBuffer) => {
                return Err(err(truncation_message(&mmap[8..data_start], data_len)));
            }
            Err(e) => return Err(err(format!("bad header: {e}"))),
        };
        let file_idx = self.files.len();
        for (name, info) in meta.tensors() {
            let (start, end) = info.data_offsets;
            if end > data_len || start > end {
                return Err(err(format!(
                    "tensor {name}: data bytes {start}..{end} lie beyond the {data_len} data bytes in the file (truncated file?)"
                )));
            }
            let dtype = StoredDType::from_safetensors(info.dtype);
            if let Some(sz) = dtype.size() {
                let want = info.shape.iter().product::<usize>() * sz;
                if want != end - start {
                    return Err(err(format!("tensor {name}: shape {:?} of {dtype} needs {want} bytes, the header gives {}", info.shape, end - start)));
                }
            }
            if self.tensors.contains_key(&name) {
                return Err(err(format!("tensor {name} appears in more than one shard")));
            }
            self.tensors.insert(
                name.clone(),
                TensorRecord {
                    file: file_idx,
                    dtype,
                    shape: info.shape.clone(),
                    start,
                    end,
                },
            );
        }
        let metadata = meta.metadata().clone().unwrap_or_default();
        self.files.push(MappedFile {
            path: path.to_path_buf(),
            mmap,
            data_start,
            metadata,
        });
        Ok(())
    }

    /// All tensor names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// The record of one tensor.
    pub fn record(&self, name: &str) -> Option<&TensorRecord> {
        self.tensors.get(name)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// True when the store holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// The files, in load order.
    pub fn files(&self) -> Vec<&Path> {
        self.files.iter().map(|f| f.path.as_path()).collect()
    }

    /// `__metadata__` entries of all files merged.
    pub fn metadata(&self) -> HashMap<String, String> {
        self.files.iter().flat_map(|f| f.metadata.clone()).collect()
    }

    /// Total bytes of tensor data.
    pub fn total_bytes(&self) -> usize {
        self.tensors.values().map(|r| r.end - r.start).sum()
    }

    fn bytes(&self, r: &TensorRecord) -> &[u8] {
        let f = &self.files[r.file];
        &f.mmap[f.data_start + r.start..f.data_start + r.end]
    }

    /// Reads a tensor, converting on the way: floats become f32, or stay bf16 when `keep_bf16`
    /// and stored as bf16; I64 stays I64.
    pub fn load(&self, name: &str, device: &Device, keep_bf16: bool) -> Result<Tensor> {
        let r = self
            .tensors
            .get(name)
            .ok_or_else(|| Error::Msg(format!("tensor {name} is not in the checkpoint")))?;
        let bytes = self.bytes(r);
        let shape = r.shape.clone();
        // Copies go through from_le_bytes: no alignment assumption about the mapped data.
        match &r.dtype {
            StoredDType::F32 => Tensor::from_f32(
                bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                shape,
                device,
            ),
            StoredDType::BF16 => {
                let v: Vec<bf16> = bytes
                    .chunks_exact(2)
                    .map(|c| bf16::from_le_bytes([c[0], c[1]]))
                    .collect();
                if keep_bf16 {
                    Tensor::from_bf16(v, shape, device)
                } else {
                    Tensor::from_f32(v.iter().map(|x| x.to_f32()).collect(), shape, device)
                }
            }
            StoredDType::F16 => Tensor::from_f32(
                bytes
                    .chunks_exact(2)
                    .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect(),
                shape,
                device,
            ),
            StoredDType::I64 => Tensor::from_i64(
                bytes
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect(),
                shape,
                device,
            ),
            StoredDType::Other(d) => Err(Error::Msg(format!(
                "tensor {name} has unsupported dtype {d}"
            ))),
        }
    }
}
