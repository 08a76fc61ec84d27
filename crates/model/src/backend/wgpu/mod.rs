//! The wgpu backend: the same op families as the CPU backend, as WGSL compute kernels
//! (`kernels/*.wgsl`) on any adapter wgpu opens (Vulkan, Metal, DX12; Mesa's lavapipe in CI).
//!
//! A tensor's data is one device buffer ([`WgpuStorage`]): f32 as words, bf16 two to a word,
//! i64 as two words. Ops record into one pending command encoder per device; nothing is
//! submitted until a result is read back, so a flow step (every layer of the expert and the
//! Euler update) goes to the queue as one submission. Weights are uploaded once, at load, and
//! stay on the device; a weight larger than one storage binding is bound window by window.
//!
//! Parity with the CPU backend is tested op by op (`tests/kernels.rs`) and on the whole policy
//! forward and Qwen3.5 logits (`tests/wgpu_parity.rs`); bad inputs in `tests/wgpu_bad_input.rs`.

mod attention;
mod context;
mod elementwise;
mod matmul;
mod movement;
mod pool;
mod registry;
mod report;
mod sequence;

pub use context::{dispatch_stats, set_options, synchronize, DispatchStats, WgpuOptions};
pub use report::{adapters_report, no_adapter_hint, AdapterReport};

use crate::backend::{
    AttentionDims, BackendStorage, BinaryOp, DeltaRuleDims, DeltaRuleMode, MaskSpec, MatmulDims,
    NormOp, Storage, UnaryOp,
};
use crate::{DType, Device, Error, Result};
use context::WgpuContext;
use half::bf16;
use pool::GpuBuffer;
use std::sync::Arc;

/// Device storage of one tensor.
#[derive(Clone, Debug)]
pub(crate) struct WgpuStorage {
    buf: Arc<GpuBuffer>,
    /// Elements.
    len: usize,
    dtype: DType,
}

/// Bytes `len` elements of `dtype` occupy on the device.
fn bytes_of(dtype: DType, len: usize) -> u64 {
    (len * dtype.size_in_bytes()) as u64
}

impl WgpuStorage {
    fn ctx(&self) -> &Arc<WgpuContext> {
        self.buf.ctx()
    }

    /// Bytes of data held.
    #[cfg(test)]
    pub(crate) fn size_in_bytes(&self) -> usize {
        bytes_of(self.dtype, self.len) as usize
    }

    fn new(buf: GpuBuffer, len: usize, dtype: DType) -> WgpuStorage {
        WgpuStorage {
            buf: Arc::new(buf),
            len,
            dtype,
        }
    }

    pub(crate) fn from_f32(data: &[f32], ordinal: usize) -> Result<WgpuStorage> {
        let ctx = WgpuContext::get(ordinal)?;
        let buf = ctx.upload("an f32 tensor", bytemuck::cast_slice(data))?;
        Ok(WgpuStorage::new(buf, data.len(), DType::F32))
    }

    pub(crate) fn from_bf16(data: &[bf16], ordinal: usize) -> Result<WgpuStorage> {
        let ctx = WgpuContext::get(ordinal)?;
        let buf = ctx.upload("a bf16 tensor", bytemuck::cast_slice(data))?;
        Ok(WgpuStorage::new(buf, data.len(), DType::BF16))
    }

    pub(crate) fn from_i64(data: &[i64], ordinal: usize) -> Result<WgpuStorage> {
        let ctx = WgpuContext::get(ordinal)?;
        let buf = ctx.upload("an i64 tensor", bytemuck::cast_slice(data))?;
        Ok(WgpuStorage::new(buf, data.len(), DType::I64))
    }

    pub(crate) fn zeros(len: usize, ordinal: usize) -> Result<WgpuStorage> {
        let ctx = WgpuContext::get(ordinal)?;
        let out = WgpuStorage::output(&ctx, "zeros", len, DType::F32)?;
        ctx.clear(&out.buf, bytes_of(DType::F32, len))?;
        Ok(out)
    }

    /// A fresh (pooled, uninitialised) result of `len` elements.
    fn output(ctx: &Arc<WgpuContext>, op: &str, len: usize, dtype: DType) -> Result<WgpuStorage> {
        let buf = ctx.output(op, bytes_of(dtype, len))?;
        Ok(WgpuStorage::new(buf, len, dtype))
    }

    /// Small host data (ids, ranges) for one op.
    fn upload_u32(ctx: &Arc<WgpuContext>, what: &str, data: &[u32]) -> Result<GpuBuffer> {
        ctx.upload(what, bytemuck::cast_slice(data))
    }

    /// The dtype error of an op that takes f32 only.
    fn f32_only(&self, op: &'static str) -> Result<()> {
        match self.dtype {
            DType::F32 => Ok(()),
            found => Err(Error::DType {
                op,
                expected: "f32",
                found,
            }),
        }
    }

    fn same_device(&self, other: &WgpuStorage, op: &'static str) -> Result<()> {
        if Arc::ptr_eq(self.ctx(), other.ctx()) {
            Ok(())
        } else {
            Err(Error::DeviceMismatch {
                op,
                lhs: self.device(),
                rhs: other.device(),
            })
        }
    }

    fn raw_bytes(&self) -> Result<Vec<u8>> {
        self.ctx().read(&self.buf, bytes_of(self.dtype, self.len))
    }

    /// A copy on the host, for the few data-movement ops on bf16 tensors (weights being
    /// reshaped at load), which the word-based kernels cannot split inside a word.
    fn to_cpu(&self) -> Result<crate::backend::cpu::CpuStorage> {
        use crate::backend::cpu::CpuStorage;
        let bytes = self.raw_bytes()?;
        Ok(match self.dtype {
            DType::F32 => CpuStorage::F32(bytemuck::pod_collect_to_vec(&bytes)),
            DType::BF16 => CpuStorage::BF16(bytemuck::pod_collect_to_vec(&bytes)),
            DType::I64 => CpuStorage::I64(bytemuck::pod_collect_to_vec(&bytes)),
        })
    }

    fn uploaded(&self, cpu: crate::backend::cpu::CpuStorage) -> Result<WgpuStorage> {
        use crate::backend::cpu::CpuStorage;
        let ordinal = self.ctx().ordinal;
        match cpu {
            CpuStorage::F32(v) => WgpuStorage::from_f32(&v, ordinal),
            CpuStorage::BF16(v) => WgpuStorage::from_bf16(&v, ordinal),
            CpuStorage::I64(v) => WgpuStorage::from_i64(&v, ordinal),
            CpuStorage::Packed(_) => Err(Error::PackedWeight { op: "to wgpu" }),
        }
    }
}

impl BackendStorage for WgpuStorage {
    fn into_storage(self) -> Storage {
        Storage::Wgpu(self)
    }

    fn from_storage(storage: &Storage) -> Option<&Self> {
        match storage {
            Storage::Wgpu(s) => Some(s),
            _ => None,
        }
    }

    fn device(&self) -> Device {
        Device::Wgpu(self.ctx().ordinal)
    }

    fn dtype(&self) -> DType {
        self.dtype
    }

    fn to_f32_vec(&self) -> Result<Vec<f32>> {
        match self.dtype {
            DType::F32 => Ok(bytemuck::pod_collect_to_vec(&self.raw_bytes()?)),
            _ => self.to_dtype(DType::F32)?.to_f32_vec(),
        }
    }

    fn to_i64_vec(&self) -> Result<Vec<i64>> {
        match self.dtype {
            DType::I64 => Ok(bytemuck::pod_collect_to_vec(&self.raw_bytes()?)),
            found => Err(Error::DType {
                op: "to_i64_vec",
                expected: "i64",
                found,
            }),
        }
    }

    fn to_dtype(&self, dtype: DType) -> Result<Self> {
        elementwise::to_dtype(self, dtype)
    }

    fn matmul(&self, rhs: &Self, dims: MatmulDims) -> Result<Self> {
        matmul::matmul(self, rhs, None, dims)
    }

    fn linear(&self, weight: &Self, bias: Option<&Self>, dims: MatmulDims) -> Result<Self> {
        matmul::matmul(self, weight, bias, dims)
    }

    fn unary(&self, op: UnaryOp) -> Result<Self> {
        elementwise::unary(self, op)
    }

    fn binary(&self, rhs: &Self, op: BinaryOp) -> Result<Self> {
        elementwise::binary(self, rhs, op)
    }

    fn norm(
        &self,
        op: NormOp,
        row_len: usize,
        weight: Option<&Self>,
        bias: Option<&Self>,
    ) -> Result<Self> {
        elementwise::norm(self, op, row_len, weight, bias, None)
    }

    fn gated_rms_norm(&self, gate: &Self, weight: &Self, eps: f32, row_len: usize) -> Result<Self> {
        elementwise::norm(
            self,
            NormOp::Rms { eps },
            row_len,
            Some(weight),
            None,
            Some(gate),
        )
    }

    fn rope(
        &self,
        cos: &Self,
        sin: &Self,
        tokens: usize,
        heads: usize,
        head_dim: usize,
        rotary_dim: usize,
    ) -> Result<Self> {
        elementwise::rope(self, cos, sin, [tokens, heads, head_dim, rotary_dim])
    }

    fn attention(
        &self,
        k: &Self,
        v: &Self,
        dims: AttentionDims,
        mask: &MaskSpec<'_, Self>,
    ) -> Result<Self> {
        attention::attention(self, k, v, dims, mask)
    }

    fn causal_conv1d_silu(
        &self,
        weight: &Self,
        state: Option<&Self>,
        len: usize,
        channels: usize,
        kernel: usize,
    ) -> Result<(Self, Self)> {
        sequence::causal_conv1d_silu(self, weight, state, len, channels, kernel)
    }

    fn gated_delta_rule(
        &self,
        k: &Self,
        v: &Self,
        g: &Self,
        beta: &Self,
        state: Option<&Self>,
        dims: DeltaRuleDims,
        mode: DeltaRuleMode,
    ) -> Result<(Self, Self)> {
        sequence::gated_delta_rule(self, k, v, g, beta, state, dims, mode)
    }

    fn index_select_rows(&self, ids: &[usize], row_len: usize) -> Result<Self> {
        movement::index_select_rows(self, ids, row_len)
    }

    fn scatter_rows(&self, rows: &[usize], src: &Self, row_len: usize) -> Result<Self> {
        movement::scatter_rows(self, rows, src, row_len)
    }

    fn permute(&self, dims: &[usize], perm: &[usize]) -> Result<Self> {
        movement::permute(self, dims, perm)
    }

    fn narrow_last(&self, row_len: usize, start: usize, len: usize) -> Result<Self> {
        movement::narrow_last(self, row_len, start, len)
    }

    fn cat_last(&self, rest: &[&Self], row_lens: &[usize]) -> Result<Self> {
        movement::cat_last(self, rest, row_lens)
    }

    fn cat_rows(&self, rest: &[&Self]) -> Result<Self> {
        movement::cat_rows(self, rest)
    }
}
