//! [`Storage`]: the data of one tensor, on one backend, and the dispatch of every op family to
//! that backend. Ops with several operands match the whole tuple: all on one backend runs there,
//! anything else is a typed error (a device mismatch, or an absent weight named by the op).
//!
//! Constructors go through here per device, so a device this build has no backend for fails
//! once, at construction, with "built without …".

use super::cpu::CpuStorage;
#[cfg(feature = "wgpu")]
use super::wgpu::WgpuStorage;
use super::{
    AttentionDims, BackendStorage, BinaryOp, DeltaRuleDims, DeltaRuleMode, MaskSpec, MatmulDims,
    NormOp, UnaryOp,
};
use crate::{DType, Device, Error, Result};
use half::bf16;
use std::sync::Arc;

/// Storage of one tensor: one variant per compiled backend, plus the data-less placeholder of a
/// weight that could not be loaded.
#[derive(Debug)]
pub(crate) enum Storage {
    /// Host memory (faer GEMM, rayon loops).
    Cpu(CpuStorage),
    /// A buffer on a wgpu adapter (WGSL kernels).
    #[cfg(feature = "wgpu")]
    Wgpu(WgpuStorage),
    /// A weight the checkpoint lacks or holds with another shape or dtype; see [`AbsentWeight`].
    Absent(AbsentWeight),
}

/// The placeholder the weight loader hands out for a missing or mis-shaped tensor: the tensor
/// around it has the expected shape, this holds no data (whatever that shape's size), so model
/// construction goes on and the load report lists every problem at once; `finish_strict` then
/// fails before anything is computed.
///
/// It never yields a number: shape-only transforms that model code applies at load (elementwise
/// maps such as a norm weight's +1, dtype casts, the linear-weight hook, reshapes) give another
/// placeholder, and every op that reads values (products, norms, gathers, copies to the host, …)
/// fails with [`Error::AbsentWeight`] naming the weight.
#[derive(Clone, Debug)]
pub(crate) struct AbsentWeight {
    name: Arc<str>,
    device: Device,
    dtype: DType,
}

impl AbsentWeight {
    fn error(&self, op: &'static str) -> Error {
        Error::AbsentWeight {
            name: self.name.to_string(),
            op,
        }
    }
}

/// The error for operands that do not share a backend: an absent weight among them, named, or
/// else a device mismatch.
fn mismatch(op: &'static str, lhs: &Storage, rhs: &Storage) -> Error {
    match (lhs, rhs) {
        (Storage::Absent(a), _) | (_, Storage::Absent(a)) => a.error(op),
        _ => Error::DeviceMismatch {
            op,
            lhs: lhs.device(),
            rhs: rhs.device(),
        },
    }
}

/// `rhs` as the storage of `lhs`'s backend `B` (inferred from where the result goes).
fn operand<'a, B: BackendStorage>(
    op: &'static str,
    lhs: &Storage,
    rhs: &'a Storage,
) -> Result<&'a B> {
    B::from_storage(rhs).ok_or_else(|| mismatch(op, lhs, rhs))
}

/// [`operand`] for an optional operand.
fn optional<'a, B: BackendStorage>(
    op: &'static str,
    lhs: &Storage,
    rhs: Option<&'a Storage>,
) -> Result<Option<&'a B>> {
    rhs.map(|r| operand(op, lhs, r)).transpose()
}

fn wrap_pair<B: BackendStorage>((a, b): (B, B)) -> (Storage, Storage) {
    (a.into_storage(), b.into_storage())
}

/// Binds `$s` to the backend storage of `$storage` and evaluates `$body` (a `Result`) with it,
/// once per backend; an absent weight fails with an error naming it and `$op`.
macro_rules! on_backend {
    ($storage:expr, $op:expr, |$s:ident| $body:expr) => {
        match $storage {
            Storage::Cpu($s) => $body,
            #[cfg(feature = "wgpu")]
            Storage::Wgpu($s) => $body,
            Storage::Absent(absent) => Err(absent.error($op)),
        }
    };
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_unavailable() -> Error {
    Error::BackendUnavailable(
        "wgpu: built without the `wgpu` feature (rebuild with `--features wgpu`, or use --device cpu)"
            .into(),
    )
}

impl Storage {
    /// f32 data on `device`.
    pub(crate) fn from_f32(data: Vec<f32>, device: &Device) -> Result<Storage> {
        match device {
            Device::Cpu => Ok(Storage::Cpu(CpuStorage::F32(data))),
            #[cfg(feature = "wgpu")]
            Device::Wgpu(n) => Ok(Storage::Wgpu(WgpuStorage::from_f32(&data, *n)?)),
            #[cfg(not(feature = "wgpu"))]
            Device::Wgpu(_) => Err(wgpu_unavailable()),
        }
    }

    /// bf16 data on `device`.
    pub(crate) fn from_bf16(data: Vec<bf16>, device: &Device) -> Result<Storage> {
        match device {
            Device::Cpu => Ok(Storage::Cpu(CpuStorage::BF16(data))),
            #[cfg(feature = "wgpu")]
            Device::Wgpu(n) => Ok(Storage::Wgpu(WgpuStorage::from_bf16(&data, *n)?)),
            #[cfg(not(feature = "wgpu"))]
            Device::Wgpu(_) => Err(wgpu_unavailable()),
        }
    }

    /// i64 data on `device`.
    pub(crate) fn from_i64(data: Vec<i64>, device: &Device) -> Result<Storage> {
        match device {
            Device::Cpu => Ok(Storage::Cpu(CpuStorage::I64(data))),
            #[cfg(feature = "wgpu")]
            Device::Wgpu(n) => Ok(Storage::Wgpu(WgpuStorage::from_i64(&data, *n)?)),
            #[cfg(not(feature = "wgpu"))]
            Device::Wgpu(_) => Err(wgpu_unavailable()),
        }
    }

    /// `len` f32 zeros on `device`.
    pub(crate) fn zeros(len: usize, device: &Device) -> Result<Storage> {
        match device {
            Device::Cpu => Ok(Storage::Cpu(CpuStorage::F32(vec![0.0; len]))),
            #[cfg(feature = "wgpu")]
            Device::Wgpu(n) => Ok(Storage::Wgpu(WgpuStorage::zeros(len, *n)?)),
            #[cfg(not(feature = "wgpu"))]
            Device::Wgpu(_) => Err(wgpu_unavailable()),
        }
    }

    /// The data-less placeholder of weight `name` (see [`AbsentWeight`]).
    pub(crate) fn absent(name: &str, device: Device, dtype: DType) -> Storage {
        Storage::Absent(AbsentWeight {
            name: name.into(),
            device,
            dtype,
        })
    }

    pub(crate) fn device(&self) -> Device {
        match self {
            Storage::Cpu(s) => s.device(),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => s.device(),
            Storage::Absent(a) => a.device,
        }
    }

    pub(crate) fn dtype(&self) -> DType {
        match self {
            Storage::Cpu(s) => s.dtype(),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => s.dtype(),
            Storage::Absent(a) => a.dtype,
        }
    }

    /// Bytes of data held (0 for an absent weight).
    #[cfg(test)]
    pub(crate) fn size_in_bytes(&self) -> usize {
        match self {
            Storage::Cpu(s) => s.size_in_bytes(),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => s.size_in_bytes(),
            Storage::Absent(_) => 0,
        }
    }

    pub(crate) fn to_f32_vec(&self) -> Result<Vec<f32>> {
        on_backend!(self, "to_vec_f32", |s| s.to_f32_vec())
    }

    pub(crate) fn to_i64_vec(&self) -> Result<Vec<i64>> {
        on_backend!(self, "to_vec_i64", |s| s.to_i64_vec())
    }

    pub(crate) fn to_dtype(&self, dtype: DType) -> Result<Storage> {
        match self {
            Storage::Cpu(s) => s.to_dtype(dtype).map(Storage::Cpu),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => s.to_dtype(dtype).map(Storage::Wgpu),
            Storage::Absent(a) => Ok(Storage::Absent(AbsentWeight { dtype, ..a.clone() })),
        }
    }

    /// The backend's linear-weight hook ([`BackendStorage::prepare_linear_weight`]); `None`
    /// keeps the weight as it is (so does an absent one).
    pub(crate) fn prepare_linear_weight(&self, n: usize, k: usize) -> Result<Option<Storage>> {
        match self {
            Storage::Cpu(s) => Ok(s.prepare_linear_weight(n, k)?.map(Storage::Cpu)),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => Ok(s.prepare_linear_weight(n, k)?.map(Storage::Wgpu)),
            Storage::Absent(_) => Ok(None),
        }
    }

    /// The backend's bf16-compute linear-weight hook
    /// ([`BackendStorage::prepare_linear_weight_bf16`]); `None` where it has none.
    pub(crate) fn prepare_linear_weight_bf16(&self, n: usize, k: usize) -> Result<Option<Storage>> {
        match self {
            Storage::Cpu(s) => Ok(s.prepare_linear_weight_bf16(n, k)?.map(Storage::Cpu)),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => Ok(s.prepare_linear_weight_bf16(n, k)?.map(Storage::Wgpu)),
            Storage::Absent(_) => Ok(None),
        }
    }

    /// The CPU backend's packed panels of this [n, k] weight, whatever the shape (a hook for
    /// tests and benchmarks of the packed kernel; model code uses the linear-weight hook).
    pub(crate) fn pack_for_cpu_linear(&self, n: usize, k: usize) -> Result<Storage> {
        match self {
            Storage::Cpu(s) => s.pack_for_linear(n, k).map(Storage::Cpu),
            // Another backend answers Error::Unsupported here.
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => Err(s.unsupported("pack_for_cpu_linear")),
            Storage::Absent(a) => Err(a.error("pack_for_cpu_linear")),
        }
    }

    /// Whether this is a weight packed for bf16 compute.
    pub(crate) fn computes_in_bf16(&self) -> bool {
        matches!(self, Storage::Cpu(s) if s.computes_in_bf16())
    }

    /// Whether this is a weight in the CPU backend's packed panel layout.
    pub(crate) fn is_packed_for_linear(&self) -> bool {
        matches!(self, Storage::Cpu(s) if s.is_packed())
    }

    pub(crate) fn matmul(&self, rhs: &Storage, dims: MatmulDims) -> Result<Storage> {
        match (self, rhs) {
            (Storage::Cpu(a), Storage::Cpu(b)) => a.matmul(b, dims).map(Storage::Cpu),
            #[cfg(feature = "wgpu")]
            (Storage::Wgpu(a), Storage::Wgpu(b)) => a.matmul(b, dims).map(Storage::Wgpu),
            (lhs, rhs) => Err(mismatch("matmul", lhs, rhs)),
        }
    }

    pub(crate) fn linear(
        &self,
        weight: &Storage,
        bias: Option<&Storage>,
        dims: MatmulDims,
    ) -> Result<Storage> {
        let bias_op = "linear (bias)";
        match (self, weight) {
            (Storage::Cpu(x), Storage::Cpu(w)) => x
                .linear(w, optional(bias_op, self, bias)?, dims)
                .map(Storage::Cpu),
            #[cfg(feature = "wgpu")]
            (Storage::Wgpu(x), Storage::Wgpu(w)) => x
                .linear(w, optional(bias_op, self, bias)?, dims)
                .map(Storage::Wgpu),
            (lhs, rhs) => Err(mismatch("linear", lhs, rhs)),
        }
    }

    pub(crate) fn unary(&self, op: UnaryOp) -> Result<Storage> {
        match self {
            Storage::Cpu(s) => s.unary(op).map(Storage::Cpu),
            #[cfg(feature = "wgpu")]
            Storage::Wgpu(s) => s.unary(op).map(Storage::Wgpu),
            // A load-time transform of a weight (a norm's +1, A_log's −exp) keeps it absent.
            Storage::Absent(a) => Ok(Storage::Absent(a.clone())),
        }
    }

    pub(crate) fn binary(&self, rhs: &Storage, op: BinaryOp) -> Result<Storage> {
        match (self, rhs) {
            (Storage::Cpu(a), Storage::Cpu(b)) => a.binary(b, op).map(Storage::Cpu),
            #[cfg(feature = "wgpu")]
            (Storage::Wgpu(a), Storage::Wgpu(b)) => a.binary(b, op).map(Storage::Wgpu),
            (lhs, rhs) => Err(mismatch("binary", lhs, rhs)),
        }
    }

    pub(crate) fn norm(
        &self,
        op: NormOp,
        row_len: usize,
        weight: Option<&Storage>,
        bias: Option<&Storage>,
    ) -> Result<Storage> {
        let name = match op {
            NormOp::Rms { .. } => "rms_norm",
            NormOp::Layer { .. } => "layer_norm",
            NormOp::L2 { .. } => "l2_norm",
        };
        on_backend!(self, name, |x| x
            .norm(
                op,
                row_len,
                optional(name, self, weight)?,
                optional(name, self, bias)?
            )
            .map(BackendStorage::into_storage))
    }

    pub(crate) fn gated_rms_norm(
        &self,
        gate: &Storage,
        weight: &Storage,
        eps: f32,
        row_len: usize,
    ) -> Result<Storage> {
        let op = "gated_rms_norm";
        on_backend!(self, op, |x| x
            .gated_rms_norm(
                operand(op, self, gate)?,
                operand(op, self, weight)?,
                eps,
                row_len
            )
            .map(BackendStorage::into_storage))
    }

    pub(crate) fn rope(
        &self,
        cos: &Storage,
        sin: &Storage,
        tokens: usize,
        heads: usize,
        head_dim: usize,
        rotary_dim: usize,
    ) -> Result<Storage> {
        on_backend!(self, "rope", |x| x
            .rope(
                operand("rope", self, cos)?,
                operand("rope", self, sin)?,
                tokens,
                heads,
                head_dim,
                rotary_dim
            )
            .map(BackendStorage::into_storage))
    }

    pub(crate) fn attention(
        &self,
        k: &Storage,
        v: &Storage,
        dims: AttentionDims,
        mask: &MaskSpec<'_, Storage>,
    ) -> Result<Storage> {
        let op = "attention";
        on_backend!(self, op, |q| {
            let mask = match *mask {
                MaskSpec::None => MaskSpec::None,
                MaskSpec::Causal { offset } => MaskSpec::Causal { offset },
                MaskSpec::Segments(s) => MaskSpec::Segments(s),
                MaskSpec::Visible(m) => MaskSpec::Visible(operand("attention mask", self, m)?),
            };
            q.attention(operand(op, self, k)?, operand(op, self, v)?, dims, &mask)
                .map(BackendStorage::into_storage)
        })
    }

    pub(crate) fn causal_conv1d_silu(
        &self,
        weight: &Storage,
        state: Option<&Storage>,
        len: usize,
        channels: usize,
        kernel: usize,
    ) -> Result<(Storage, Storage)> {
        let op = "causal_conv1d";
        on_backend!(self, op, |x| x
            .causal_conv1d_silu(
                operand(op, self, weight)?,
                optional(op, self, state)?,
                len,
                channels,
                kernel
            )
            .map(wrap_pair))
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn gated_delta_rule(
        &self,
        k: &Storage,
        v: &Storage,
        g: &Storage,
        beta: &Storage,
        state: Option<&Storage>,
        dims: DeltaRuleDims,
        mode: DeltaRuleMode,
    ) -> Result<(Storage, Storage)> {
        let op = "gated_delta_rule";
        on_backend!(self, op, |q| q
            .gated_delta_rule(
                operand(op, self, k)?,
                operand(op, self, v)?,
                operand(op, self, g)?,
                operand(op, self, beta)?,
                optional(op, self, state)?,
                dims,
                mode
            )
            .map(wrap_pair))
    }

    pub(crate) fn index_select_rows(&self, ids: &[usize], row_len: usize) -> Result<Storage> {
        on_backend!(self, "embedding", |s| s
            .index_select_rows(ids, row_len)
            .map(BackendStorage::into_storage))
    }

    pub(crate) fn scatter_rows(
        &self,
        rows: &[usize],
        src: &Storage,
        row_len: usize,
    ) -> Result<Storage> {
        match (self, src) {
            (Storage::Cpu(t), Storage::Cpu(s)) => {
                t.scatter_rows(rows, s, row_len).map(Storage::Cpu)
            }
            #[cfg(feature = "wgpu")]
            (Storage::Wgpu(t), Storage::Wgpu(s)) => {
                t.scatter_rows(rows, s, row_len).map(Storage::Wgpu)
            }
            (lhs, rhs) => Err(mismatch("scatter_rows", lhs, rhs)),
        }
    }

    pub(crate) fn permute(&self, dims: &[usize], perm: &[usize]) -> Result<Storage> {
        on_backend!(self, "permute", |s| s
            .permute(dims, perm)
            .map(BackendStorage::into_storage))
    }

    pub(crate) fn narrow_last(&self, row_len: usize, start: usize, len: usize) -> Result<Storage> {
        on_backend!(self, "narrow", |s| s
            .narrow_last(row_len, start, len)
            .map(BackendStorage::into_storage))
    }

    /// Concatenates `self` and `rest` along the last dimension (rows of `row_lens`).
    pub(crate) fn cat_last(&self, rest: &[&Storage], row_lens: &[usize]) -> Result<Storage> {
        on_backend!(self, "cat", |s| {
            let rest = rest
                .iter()
                .map(|p| operand("cat", self, p))
                .collect::<Result<Vec<_>>>()?;
            s.cat_last(&rest, row_lens)
                .map(BackendStorage::into_storage)
        })
    }

    /// Concatenates `self` and `rest` along the first dimension.
    pub(crate) fn cat_rows(&self, rest: &[&Storage]) -> Result<Storage> {
        on_backend!(self, "cat", |s| {
            let rest = rest
                .iter()
                .map(|p| operand("cat", self, p))
                .collect::<Result<Vec<_>>>()?;
            s.cat_rows(&rest).map(BackendStorage::into_storage)
        })
    }
}
