//! The backend seam. A [`Tensor`](crate::Tensor) holds a [`Storage`], an enum with one variant
//! per compiled backend; each op family is one method of the crate-private [`BackendStorage`]
//! trait, implemented once per backend. [`Storage`] dispatches every op to the variant's backend
//! (on the operand pair or tuple, so operands on two devices are a typed
//! [`Error::DeviceMismatch`](crate::Error::DeviceMismatch)). Model code never names a backend: it
//! calls tensor methods, and `tensor.rs` never names one either.
//!
//! Op families are coarse on purpose (a whole attention, a whole gated delta rule), so a GPU
//! backend can fuse them and a CPU backend can parallelise them over heads. A backend that lacks
//! one keeps the trait's default, which returns [`Error::Unsupported`](crate::Error::Unsupported).

pub(crate) mod cpu;
pub mod reference;
mod storage;
#[cfg(feature = "wgpu")]
pub mod wgpu;

pub(crate) use storage::Storage;

use crate::{DType, Device, Error, Result};

/// Elementwise unary ops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum UnaryOp {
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
pub(crate) enum BinaryOp {
    /// a + b
    Add,
    /// a · b
    Mul,
}

/// Row normalisations over the last dimension.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum NormOp {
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

/// Which keys each query may see in [`BackendStorage::attention`]; `S` is the storage type of the
/// explicit mask ([`Storage`] at the seam, a backend's own storage below it).
#[derive(Debug)]
pub(crate) enum MaskSpec<'a, S> {
    /// Every query sees every key.
    None,
    /// Query i sees keys 0..=offset+i (a prefix of `offset` cached keys, then causal).
    Causal { offset: usize },
    /// Block-diagonal, bidirectional: consecutive segments of these lengths (queries = keys).
    Segments(&'a [usize]),
    /// An explicit [lq, lk] f32 mask: 1 visible, 0 hidden.
    Visible(&'a S),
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

/// The op families every backend implements. Shapes were validated by the caller (`Tensor`);
/// operands were matched to this backend by [`Storage`]. Every op has a default that reports it
/// as unsupported, so a new backend can start with a few ops and grow.
pub(crate) trait BackendStorage: Sized {
    /// This backend's variant of [`Storage`].
    fn into_storage(self) -> Storage;
    /// `storage` as this backend's storage, when it lives on this backend.
    fn from_storage(storage: &Storage) -> Option<&Self>;
    fn device(&self) -> Device;
    fn dtype(&self) -> DType;
    fn to_f32_vec(&self) -> Result<Vec<f32>>;

    /// The typed error of an op this backend does not have.
    fn unsupported(&self, op: &'static str) -> Error {
        Error::Unsupported {
            op,
            device: self.device(),
        }
    }

    fn to_i64_vec(&self) -> Result<Vec<i64>> {
        Err(self.unsupported("to_vec_i64"))
    }
    fn to_dtype(&self, _dtype: DType) -> Result<Self> {
        Err(self.unsupported("to_dtype"))
    }
    /// The linear-weight hook, called once per Linear layer at load: this [n, k] weight in the
    /// form this backend's `linear` is fastest with, or `None` to keep it as it is (the default).
    /// The CPU backend packs it into GEMM panels where its packed kernel beats faer.
    fn prepare_linear_weight(&self, _n: usize, _k: usize) -> Result<Option<Self>> {
        Ok(None)
    }
    /// The fast mode's linear-weight hook: this [n, k] weight prepared for bf16 compute (x
    /// rounded to bf16 per product, products accumulated in f32), or `None` where the backend
    /// has no bf16 compute for it (the default; the caller then uses `prepare_linear_weight`).
    fn prepare_linear_weight_bf16(&self, _n: usize, _k: usize) -> Result<Option<Self>> {
        Ok(None)
    }
    fn matmul(&self, _rhs: &Self, _dims: MatmulDims) -> Result<Self> {
        Err(self.unsupported("matmul"))
    }
    /// x · Wᵀ (+ bias) for a shared weight W [N, K] (`dims.batch` = 1, `rhs_transposed`).
    fn linear(&self, _weight: &Self, _bias: Option<&Self>, _dims: MatmulDims) -> Result<Self> {
        Err(self.unsupported("linear"))
    }
    fn unary(&self, _op: UnaryOp) -> Result<Self> {
        Err(self.unsupported("unary"))
    }
    /// `rhs` repeats over `self` (whose length is a multiple of its length).
    fn binary(&self, _rhs: &Self, _op: BinaryOp) -> Result<Self> {
        Err(self.unsupported("binary"))
    }
    fn norm(
        &self,
        _op: NormOp,
        _row_len: usize,
        _weight: Option<&Self>,
        _bias: Option<&Self>,
    ) -> Result<Self> {
        Err(self.unsupported("norm"))
    }
    /// rms_norm(x)·w·silu(gate) over rows of `row_len`.
    fn gated_rms_norm(
        &self,
        _gate: &Self,
        _weight: &Self,
        _eps: f32,
        _row_len: usize,
    ) -> Result<Self> {
        Err(self.unsupported("gated_rms_norm"))
    }
    /// Rotate dims [0, rotary_dim) of each head (NeoX pairing i ↔ i + rotary_dim/2) of a
    /// [tokens, heads, head_dim] tensor with per-token cos/sin tables [tokens, rotary_dim].
    fn rope(
        &self,
        _cos: &Self,
        _sin: &Self,
        _tokens: usize,
        _heads: usize,
        _head_dim: usize,
        _rotary_dim: usize,
    ) -> Result<Self> {
        Err(self.unsupported("rope"))
    }
    fn attention(
        &self,
        _k: &Self,
        _v: &Self,
        _dims: AttentionDims,
        _mask: &MaskSpec<'_, Self>,
    ) -> Result<Self> {
        Err(self.unsupported("attention"))
    }
    /// Depthwise causal conv over [len, channels] with weight [channels, kernel] and the last
    /// `kernel` pre-conv inputs as state [kernel, channels]; returns (silu(conv), new state).
    fn causal_conv1d_silu(
        &self,
        _weight: &Self,
        _state: Option<&Self>,
        _len: usize,
        _channels: usize,
        _kernel: usize,
    ) -> Result<(Self, Self)> {
        Err(self.unsupported("causal_conv1d_silu"))
    }
    #[allow(clippy::too_many_arguments)]
    fn gated_delta_rule(
        &self,
        _k: &Self,
        _v: &Self,
        _g: &Self,
        _beta: &Self,
        _state: Option<&Self>,
        _dims: DeltaRuleDims,
        _mode: DeltaRuleMode,
    ) -> Result<(Self, Self)> {
        Err(self.unsupported("gated_delta_rule"))
    }
    fn index_select_rows(&self, _ids: &[usize], _row_len: usize) -> Result<Self> {
        Err(self.unsupported("index_select_rows"))
    }
    /// Replaces rows `rows[i]` of self ([n, row_len]) with row i of `src`.
    fn scatter_rows(&self, _rows: &[usize], _src: &Self, _row_len: usize) -> Result<Self> {
        Err(self.unsupported("scatter_rows"))
    }
    /// General permutation copy of a tensor with `dims` into order `perm`.
    fn permute(&self, _dims: &[usize], _perm: &[usize]) -> Result<Self> {
        Err(self.unsupported("permute"))
    }
    /// Columns [start, start+len) of every row of length `row_len`.
    fn narrow_last(&self, _row_len: usize, _start: usize, _len: usize) -> Result<Self> {
        Err(self.unsupported("narrow"))
    }
    /// Concatenates `self` and `rest` along the last dimension, rows of lengths `row_lens` (one
    /// per part, `self` first; same row count).
    fn cat_last(&self, _rest: &[&Self], _row_lens: &[usize]) -> Result<Self> {
        Err(self.unsupported("cat"))
    }
    /// Concatenates `self` and `rest` along the first dimension.
    fn cat_rows(&self, _rest: &[&Self]) -> Result<Self> {
        Err(self.unsupported("cat"))
    }
}
