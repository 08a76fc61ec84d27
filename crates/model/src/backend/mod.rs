//! The backend seam. A [`Tensor`](crate::Tensor) holds a [`Storage`]; each op family is one
//! method of the crate-private [`BackendStorage`] trait, implemented once per backend. Model code
//! never names a backend: it calls tensor methods, which dispatch on the storage variant.
//!
//! Op families are coarse on purpose (a whole attention, a whole gated delta rule), so a GPU
//! backend can fuse them and a CPU backend can parallelise them over heads.

pub(crate) mod cpu;
pub mod reference;

use crate::{DType, Device, Result};

/// Storage of one tensor on one backend.
#[derive(Debug)]
pub(crate) enum Storage {
    Cpu(cpu::CpuStorage),
}

/// Elementwise unary ops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnaryOp {
    /// x·sigmoid(x)
    Silu,
    /// 1/(1+e^-x)
    Sigmoid,
    /// e^x
    Exp,
    /// −x
    Neg,
    /// GELU, tanh approximation (`gelu_pytorch_tanh`).
    GeluTanh,
    /// GELU, exact erf form (`nn.GELU()`).
    GeluErf,
    /// log(1+e^x) with torch's threshold 20 (returns x above it).
    Softplus,
    /// x·mul + add
    Affine {
        /// Multiplier.
        mul: f32,
        /// Offset.
        add: f32,
    },
}

/// Elementwise binary ops; the right operand may repeat over the left one's leading dimensions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    /// a + b
    Add,
    /// a − b
    Sub,
    /// a · b
    Mul,
}

/// Row normalisations over the last dimension.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NormOp {
    /// x·rsqrt(mean(x²)+eps)·w (zero-centered weights get their +1 at load).
    Rms {
        /// Added to the mean of squares.
        eps: f32,
    },
    /// (x−mean)·rsqrt(var+eps)·w + b
    Layer {
        /// Added to the variance.
        eps: f32,
    },
    /// x·rsqrt(Σx²+eps) (Gated DeltaNet q/k; eps on the sum, not the mean).
    L2 {
        /// Added to the sum of squares.
        eps: f32,
    },
}

/// Which keys each query may see in [`BackendStorage::attention`].
#[derive(Debug)]
pub(crate) enum MaskSpec<'a> {
    /// Every query sees every key.
    None,
    /// Query i sees keys 0..=offset+i (a prefix of `offset` cached keys, then causal).
    Causal { offset: usize },
    /// Block-diagonal, bidirectional: consecutive segments of these lengths (queries = keys).
    Segments(&'a [usize]),
    /// An explicit [lq, lk] f32 mask: 1 visible, 0 hidden.
    Visible(&'a Storage),
}

/// Shapes of one batched matmul C[b] = A[b] · op(B[b]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatmulDims {
    pub batch: usize,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    /// B is stored as [n, k] (a torch Linear weight) rather than [k, n].
    pub rhs_transposed: bool,
    /// B has no batch dimension and is shared by every batch entry.
    pub rhs_shared: bool,
}

/// Shapes of a multi-head attention over token-major tensors q [lq, heads, head_dim],
/// k [lk, kv_heads, head_dim], v [lk, kv_heads, v_dim].
#[derive(Clone, Copy, Debug)]
pub(crate) struct AttentionDims {
    pub lq: usize,
    pub lk: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    pub v_dim: usize,
    pub scale: f32,
}

/// Shapes of a gated delta rule over q, k [len, k_heads, k_dim], v [len, v_heads, v_dim],
/// g, beta [len, v_heads] and a state [v_heads, k_dim, v_dim].
#[derive(Clone, Copy, Debug)]
pub(crate) struct DeltaRuleDims {
    pub len: usize,
    pub k_heads: usize,
    pub v_heads: usize,
    pub k_dim: usize,
    pub v_dim: usize,
}

/// How the gated delta rule is evaluated. Both give the same result up to rounding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeltaRuleMode {
    /// Token by token: S ← e^g S; S += k βᵀ(v − Sᵀk); o = Sᵀq.
    Recurrent,
    /// The WY/UT chunked form with chunks of this many tokens (64 in transformers and fla).
    Chunked(usize),
}

/// The op families every backend implements. Shapes were validated by the caller (`Tensor`).
pub(crate) trait BackendStorage: Sized {
    fn device(&self) -> Device;
    fn dtype(&self) -> DType;
    fn to_f32_vec(&self) -> Result<Vec<f32>>;
    fn to_i64_vec(&self) -> Result<Vec<i64>>;
    fn to_dtype(&self, dtype: DType) -> Result<Self>;
    fn matmul(&self, rhs: &Self, dims: MatmulDims) -> Result<Self>;
    /// x · Wᵀ (+ bias) for a shared weight W [N, K] (`dims.batch` = 1, `rhs_transposed`).
    fn linear(&self, weight: &Self, bias: Option<&Self>, dims: MatmulDims) -> Result<Self>;
    fn unary(&self, op: UnaryOp) -> Result<Self>;
    /// `rhs` has `rhs_len` elements and repeats over `self` (whose length is a multiple).
    fn binary(&self, rhs: &Self, op: BinaryOp) -> Result<Self>;
    fn norm(
        &self,
        op: NormOp,
        row_len: usize,
        weight: Option<&Self>,
        bias: Option<&Self>,
    ) -> Result<Self>;
    /// rms_norm(x)·w·silu(gate) over rows of `row_len`.
    fn gated_rms_norm(&self, gate: &Self, weight: &Self, eps: f32, row_len: usize) -> Result<Self>;
    fn softmax_rows(&self, row_len: usize) -> Result<Self>;
    /// Rotate dims [0, rotary_dim) of each head (NeoX pairing i ↔ i + rotary_dim/2) of a
    /// [tokens, heads, head_dim] tensor with per-token cos/sin tables [tokens, rotary_dim].
    fn rope(
        &self,
        cos: &Self,
        sin: &Self,
        tokens: usize,
        heads: usize,
        head_dim: usize,
        rotary_dim: usize,
    ) -> Result<Self>;
    fn attention(
        &self,
        k: &Self,
        v: &Self,
        dims: AttentionDims,
        mask: &MaskSpec<'_>,
    ) -> Result<Self>;
    /// Depthwise causal conv over [len, channels] with weight [channels, kernel] and the last
    /// `kernel` pre-conv inputs as state [kernel, channels]; returns (silu(conv), new state).
    fn causal_conv1d_silu(
        &self,
        weight: &Self,
        state: Option<&Self>,
        len: usize,
        channels: usize,
        kernel: usize,
    ) -> Result<(Self, Self)>;
    #[allow(clippy::too_many_arguments)]
    fn gated_delta_rule(
        &self,
        k: &Self,
        v: &Self,
        g: &Self,
        beta: &Self,
        state: Option<&Self>,
        dims: DeltaRuleDims,
        mode: DeltaRuleMode,
    ) -> Result<(Self, Self)>;
    fn index_select_rows(&self, ids: &[usize], row_len: usize) -> Result<Self>;
    /// Replaces rows `rows[i]` of self ([n, row_len]) with row i of `src`.
    fn scatter_rows(&self, rows: &[usize], src: &Self, row_len: usize) -> Result<Self>;
    /// General permutation copy of a tensor with `dims` into order `perm`.
    fn permute(&self, dims: &[usize], perm: &[usize]) -> Result<Self>;
    /// Columns [start, start+len) of every row of length `row_len`.
    fn narrow_last(&self, row_len: usize, start: usize, len: usize) -> Result<Self>;
    /// Concatenates along the last dimension rows of lengths `row_lens` (same row count).
    fn cat_last(parts: &[&Self], row_lens: &[usize]) -> Result<Self>;
    /// Concatenates along the first dimension.
    fn cat_rows(parts: &[&Self]) -> Result<Self>;
}

impl Storage {
    pub(crate) fn device(&self) -> Device {
        match self {
            Storage::Cpu(s) => s.device(),
        }
    }
    pub(crate) fn dtype(&self) -> DType {
        match self {
            Storage::Cpu(s) => s.dtype(),
        }
    }
}

/// Fails with "built without wgpu" (or a missing adapter) for a device this build cannot use.
pub(crate) fn check_device(device: &Device) -> Result<()> {
    match device {
        Device::Cpu => Ok(()),
        Device::Wgpu(_) => Err(crate::Error::BackendUnavailable(
            "wgpu: this build has no wgpu backend kernels yet (built without the `wgpu` feature or its kernels)".into(),
        )),
    }
}
