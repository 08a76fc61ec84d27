//! [`Tensor`]: an immutable, contiguous, row-major array on a [`Device`]. Ops validate shapes here
//! (naming them in errors) and dispatch to the backend of the tensor's storage.

use crate::backend::cpu::CpuStorage;
use crate::backend::{
    self, AttentionDims, BackendStorage, BinaryOp, DeltaRuleDims, DeltaRuleMode, MaskSpec,
    MatmulDims, NormOp, Storage, UnaryOp,
};
use crate::error::shape_err;
use crate::{DType, Device, Error, Result, Shape};
use half::bf16;
use std::sync::Arc;

/// An n-dimensional array. Cloning is cheap (the storage is shared); ops return new tensors.
#[derive(Clone)]
pub struct Tensor {
    shape: Shape,
    storage: Arc<Storage>,
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Tensor({:?}, {}, {})",
            self.shape,
            self.dtype(),
            self.device()
        )
    }
}

/// Which keys each query may attend to in [`Tensor::attention`].
#[derive(Clone, Copy, Debug)]
pub enum AttentionMask<'a> {
    /// Every query sees every key.
    None,
    /// Query i sees keys 0..=offset+i: `offset` cached keys, then causal over the new ones.
    Causal {
        /// Number of keys before the first query's own position.
        offset: usize,
    },
    /// Bidirectional within consecutive segments of these lengths (one per image), nothing across.
    Segments(&'a [usize]),
    /// Explicit [lq, lk] visibility (1 visible, 0 hidden), e.g. the MoT block-causal suffix mask.
    Visible(&'a Tensor),
}

macro_rules! dispatch {
    ($self:expr, $s:ident => $body:expr) => {
        match &*$self.storage {
            Storage::Cpu($s) => $body,
        }
    };
}

fn same_device<'a>(
    op: &'static str,
    a: &'a Tensor,
    b: &'a Tensor,
) -> Result<(&'a CpuStorage, &'a CpuStorage)> {
    match (&*a.storage, &*b.storage) {
        (Storage::Cpu(x), Storage::Cpu(y)) => Ok((x, y)),
        #[allow(unreachable_patterns)]
        _ => Err(Error::DeviceMismatch {
            op,
            lhs: a.device(),
            rhs: b.device(),
        }),
    }
}

impl Tensor {
    fn cpu(shape: Shape, s: CpuStorage) -> Tensor {
        Tensor {
            shape,
            storage: Arc::new(Storage::Cpu(s)),
        }
    }

    fn wrap(&self, shape: impl Into<Shape>, s: CpuStorage) -> Tensor {
        Tensor::cpu(shape.into(), s)
    }

    fn checked_new(shape: Shape, len: usize, device: &Device, s: CpuStorage) -> Result<Tensor> {
        backend::check_device(device)?;
        if shape.elem_count() != len {
            shape_err!("{len} elements cannot have shape {shape}");
        }
        Ok(Tensor::cpu(shape, s))
    }

    /// A tensor from f32 data (row-major) with the given shape.
    pub fn from_f32(data: Vec<f32>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let len = data.len();
        Tensor::checked_new(shape.into(), len, device, CpuStorage::F32(data))
    }

    /// A tensor from bf16 data (stored weights).
    pub fn from_bf16(data: Vec<bf16>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let len = data.len();
        Tensor::checked_new(shape.into(), len, device, CpuStorage::BF16(data))
    }

    /// A tensor from i64 data (ids, positions).
    pub fn from_i64(data: Vec<i64>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let len = data.len();
        Tensor::checked_new(shape.into(), len, device, CpuStorage::I64(data))
    }

    /// An f32 tensor of zeros.
    pub fn zeros(shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let shape = shape.into();
        let n = shape.elem_count();
        Tensor::from_f32(vec![0.0; n], shape, device)
    }

    /// The shape.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }
    /// The dimension sizes.
    pub fn dims(&self) -> &[usize] {
        self.shape.dims()
    }
    /// Size of dimension `i`.
    pub fn dim(&self, i: usize) -> Result<usize> {
        self.shape.dim(i)
    }
    /// Number of elements.
    pub fn elem_count(&self) -> usize {
        self.shape.elem_count()
    }
    /// Element type.
    pub fn dtype(&self) -> DType {
        self.storage.dtype()
    }
    /// Device of the storage.
    pub fn device(&self) -> Device {
        self.storage.device()
    }

    /// Copies the data to the host as f32 (bf16 widened, i64 cast).
    pub fn to_vec_f32(&self) -> Result<Vec<f32>> {
        dispatch!(self, s => s.to_f32_vec())
    }

    /// Copies i64 data to the host.
    pub fn to_vec_i64(&self) -> Result<Vec<i64>> {
        dispatch!(self, s => s.to_i64_vec())
    }

    /// Converts the element type (f32 ↔ bf16; anything → f32).
    pub fn to_dtype(&self, dtype: DType) -> Result<Tensor> {
        dispatch!(self, s => Ok(self.wrap(self.shape.clone(), s.to_dtype(dtype)?)))
    }

    /// Same data, another shape with the same number of elements (free).
    pub fn reshape(&self, shape: impl Into<Shape>) -> Result<Tensor> {
        let shape = shape.into();
        if shape.elem_count() != self.elem_count() {
            shape_err!("cannot reshape {} into {shape}", self.shape);
        }
        Ok(Tensor {
            shape,
            storage: self.storage.clone(),
        })
    }

    /// x [..., K] · Wᵀ + b with a torch Linear weight W [N, K] (f32 or bf16) and bias [N].
    pub fn linear(&self, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let [n, k] = weight.dims() else {
            shape_err!("linear weight must be [out, in], got {}", weight.shape)
        };
        let (n, k) = (*n, *k);
        if self.shape.last() != k {
            shape_err!(
                "linear: input {} has last dim {}, weight {} expects {k}",
                self.shape,
                self.shape.last(),
                weight.shape
            );
        }
        let m = self.shape.rows();
        let (x, w) = same_device("linear", self, weight)?;
        let b = match bias {
            Some(b) if b.dims() != [n] => shape_err!("linear bias must be [{n}], got {}", b.shape),
            Some(b) => Some(same_device("linear (bias)", self, b)?.1),
            None => None,
        };
        let y = x.linear(
            w,
            b,
            MatmulDims {
                batch: 1,
                m,
                k,
                n,
                rhs_transposed: true,
                rhs_shared: true,
            },
        )?;
        let mut dims = self.dims().to_vec();
        if let Some(last) = dims.last_mut() {
            *last = n;
        }
        Ok(self.wrap(dims, y))
    }

    /// This Linear weight [N, K] (f32 or bf16) repacked into the panel layout of the CPU GEMM
    /// kernel, for [`Tensor::linear`]. The result holds the only copy (drop `self` to free the
    /// row-major one); `linear`, `embedding` (row gathers), `to_vec_f32` and `to_dtype` (which
    /// unpack) read it, every other op returns [`Error::PackedWeight`].
    pub fn pack_for_linear(&self) -> Result<Tensor> {
        let [n, k] = *self.dims() else {
            shape_err!(
                "pack_for_linear: a Linear weight is [out, in], got {}",
                self.shape
            )
        };
        dispatch!(self, s => Ok(self.wrap(self.shape.clone(), s.pack_for_linear(n, k)?)))
    }

    /// [`Tensor::pack_for_linear`] where the packed kernel beats faer for this weight's shape
    /// class, else the same tensor.
    pub(crate) fn pack_for_linear_when_faster(&self) -> Result<Tensor> {
        match *self.dims() {
            [n, k]
                if crate::backend::cpu::packed_gemm::is_faster_than_faer(n, k)
                    && self.dtype() != DType::I64 =>
            {
                self.pack_for_linear()
            }
            _ => Ok(self.clone()),
        }
    }

    /// Whether this tensor is a weight packed by [`Tensor::pack_for_linear`].
    pub fn is_packed_for_linear(&self) -> bool {
        matches!(&*self.storage, Storage::Cpu(CpuStorage::Packed(_)))
    }

    fn matmul_impl(&self, rhs: &Tensor, rhs_transposed: bool) -> Result<Tensor> {
        let (ld, rd) = (self.dims(), rhs.dims());
        if ld.len() < 2 || rd.len() < 2 {
            shape_err!(
                "matmul needs rank ≥ 2 operands, got {} and {}",
                self.shape,
                rhs.shape
            );
        }
        let (m, k) = (ld[ld.len() - 2], ld[ld.len() - 1]);
        let (rk, n) = if rhs_transposed {
            (rd[rd.len() - 1], rd[rd.len() - 2])
        } else {
            (rd[rd.len() - 2], rd[rd.len() - 1])
        };
        if rk != k {
            shape_err!(
                "matmul: {} and {}{} disagree on the inner dimension ({k} vs {rk})",
                self.shape,
                rhs.shape,
                if rhs_transposed { "ᵀ" } else { "" }
            );
        }
        let batch: usize = ld[..ld.len() - 2].iter().product();
        let rhs_batch: usize = rd[..rd.len() - 2].iter().product();
        let rhs_shared = rd.len() == 2;
        if !rhs_shared && rhs_batch != batch {
            shape_err!(
                "matmul: batch dims of {} and {} differ",
                self.shape,
                rhs.shape
            );
        }
        let (a, b) = same_device("matmul", self, rhs)?;
        let c = a.matmul(
            b,
            MatmulDims {
                batch,
                m,
                k,
                n,
                rhs_transposed,
                rhs_shared,
            },
        )?;
        let mut dims = ld.to_vec();
        let r = dims.len();
        dims[r - 1] = n;
        Ok(self.wrap(dims, c))
    }

    /// Batched product [..., M, K] · [..., K, N] (or a shared [K, N]).
    pub fn matmul(&self, rhs: &Tensor) -> Result<Tensor> {
        self.matmul_impl(rhs, false)
    }

    /// Batched product with the right operand transposed: [..., M, K] · [..., N, K]ᵀ.
    pub fn matmul_t(&self, rhs: &Tensor) -> Result<Tensor> {
        self.matmul_impl(rhs, true)
    }

    fn unary(&self, op: UnaryOp) -> Result<Tensor> {
        dispatch!(self, s => Ok(self.wrap(self.shape.clone(), s.unary(op)?)))
    }
    /// x·sigmoid(x)
    pub fn silu(&self) -> Result<Tensor> {
        self.unary(UnaryOp::Silu)
    }
    /// 1/(1+e^-x)
    pub fn sigmoid(&self) -> Result<Tensor> {
        self.unary(UnaryOp::Sigmoid)
    }
    /// e^x
    pub fn exp(&self) -> Result<Tensor> {
        self.unary(UnaryOp::Exp)
    }
    /// −x
    pub fn neg(&self) -> Result<Tensor> {
        self.unary(UnaryOp::Neg)
    }
    /// GELU with the tanh approximation.
    pub fn gelu_tanh(&self) -> Result<Tensor> {
        self.unary(UnaryOp::GeluTanh)
    }
    /// Exact (erf) GELU.
    pub fn gelu_erf(&self) -> Result<Tensor> {
        self.unary(UnaryOp::GeluErf)
    }
    /// torch softplus (threshold 20).
    pub fn softplus(&self) -> Result<Tensor> {
        self.unary(UnaryOp::Softplus)
    }
    /// x·mul + add
    pub fn affine(&self, mul: f32, add: f32) -> Result<Tensor> {
        self.unary(UnaryOp::Affine { mul, add })
    }

    fn binary(&self, rhs: &Tensor, op: BinaryOp) -> Result<Tensor> {
        let (ld, rd) = (self.dims(), rhs.dims());
        let suffix = rd.len() <= ld.len() && ld[ld.len() - rd.len()..] == *rd;
        if !suffix || rhs.elem_count() == 0 && self.elem_count() != 0 {
            shape_err!(
                "{op:?}: {} does not broadcast over {} (it must equal its trailing dimensions)",
                rhs.shape,
                self.shape
            );
        }
        let (a, b) = same_device("binary", self, rhs)?;
        Ok(self.wrap(self.shape.clone(), a.binary(b, op)?))
    }
    /// self + rhs, rhs equal to self's shape or to its trailing dimensions.
    pub fn add(&self, rhs: &Tensor) -> Result<Tensor> {
        self.binary(rhs, BinaryOp::Add)
    }
    /// self − rhs (broadcast as in [`Tensor::add`]).
    pub fn sub(&self, rhs: &Tensor) -> Result<Tensor> {
        self.binary(rhs, BinaryOp::Sub)
    }
    /// self · rhs elementwise (broadcast as in [`Tensor::add`]).
    pub fn mul(&self, rhs: &Tensor) -> Result<Tensor> {
        self.binary(rhs, BinaryOp::Mul)
    }

    fn check_row_param(&self, what: &str, p: &Tensor) -> Result<()> {
        if p.dims() != [self.shape.last()] {
            shape_err!(
                "{what} must be [{}] for input {}, got {}",
                self.shape.last(),
                self.shape,
                p.shape
            );
        }
        Ok(())
    }

    /// RMSNorm over the last dim: x·rsqrt(mean(x²)+eps)·w.
    pub fn rms_norm(&self, weight: &Tensor, eps: f32) -> Result<Tensor> {
        self.check_row_param("rms_norm weight", weight)?;
        let (x, w) = same_device("rms_norm", self, weight)?;
        Ok(self.wrap(
            self.shape.clone(),
            x.norm(NormOp::Rms { eps }, self.shape.last(), Some(w), None)?,
        ))
    }

    /// LayerNorm over the last dim with weight and bias.
    pub fn layer_norm(&self, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
        self.check_row_param("layer_norm weight", weight)?;
        self.check_row_param("layer_norm bias", bias)?;
        let (x, w) = same_device("layer_norm", self, weight)?;
        let (_, b) = same_device("layer_norm", self, bias)?;
        Ok(self.wrap(
            self.shape.clone(),
            x.norm(NormOp::Layer { eps }, self.shape.last(), Some(w), Some(b))?,
        ))
    }

    /// x·rsqrt(Σx²+eps) over the last dim.
    pub fn l2_norm(&self, eps: f32) -> Result<Tensor> {
        dispatch!(self, s => Ok(self.wrap(self.shape.clone(), s.norm(NormOp::L2 { eps }, self.shape.last(), None, None)?)))
    }

    /// rms_norm(x)·w·silu(gate) over the last dim (plain w, not 1+w).
    pub fn gated_rms_norm(&self, gate: &Tensor, weight: &Tensor, eps: f32) -> Result<Tensor> {
        if gate.shape != self.shape {
            shape_err!(
                "gated_rms_norm gate {} must match input {}",
                gate.shape,
                self.shape
            );
        }
        self.check_row_param("gated_rms_norm weight", weight)?;
        let (x, z) = same_device("gated_rms_norm", self, gate)?;
        let (_, w) = same_device("gated_rms_norm", self, weight)?;
        Ok(self.wrap(
            self.shape.clone(),
            x.gated_rms_norm(z, w, eps, self.shape.last())?,
        ))
    }

    /// Softmax over the last dim.
    pub fn softmax_last(&self) -> Result<Tensor> {
        dispatch!(self, s => Ok(self.wrap(self.shape.clone(), s.softmax_rows(self.shape.last())?)))
    }

    /// Rotary embedding of a [tokens, heads, head_dim] tensor on its first `rotary_dim` dims, with
    /// per-token tables cos, sin [tokens, rotary_dim].
    pub fn rope(&self, cos: &Tensor, sin: &Tensor, rotary_dim: usize) -> Result<Tensor> {
        let [t, h, d] = *self.dims() else {
            shape_err!(
                "rope input must be [tokens, heads, head_dim], got {}",
                self.shape
            )
        };
        if rotary_dim > d || !rotary_dim.is_multiple_of(2) {
            shape_err!("rope: rotary_dim {rotary_dim} must be even and ≤ head_dim {d}");
        }
        if cos.dims() != [t, rotary_dim] || sin.dims() != [t, rotary_dim] {
            shape_err!(
                "rope tables must be [{t}, {rotary_dim}], got cos {} sin {}",
                cos.shape,
                sin.shape
            );
        }
        let (x, c) = same_device("rope", self, cos)?;
        let (_, s) = same_device("rope", self, sin)?;
        Ok(self.wrap(self.shape.clone(), x.rope(c, s, t, h, d, rotary_dim)?))
    }

    /// softmax(q kᵀ·scale + mask) v for q [lq, heads, d], k [lk, kv_heads, d], v [lk, kv_heads, dv];
    /// query head h reads kv head h / (heads/kv_heads). Returns [lq, heads, dv].
    pub fn attention(
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: AttentionMask<'_>,
        scale: f32,
    ) -> Result<Tensor> {
        let [lq, heads, head_dim] = *q.dims() else {
            shape_err!("attention q must be [tokens, heads, dim], got {}", q.shape)
        };
        let [lk, kv_heads, kd] = *k.dims() else {
            shape_err!(
                "attention k must be [tokens, kv_heads, dim], got {}",
                k.shape
            )
        };
        let [lv, vh, v_dim] = *v.dims() else {
            shape_err!(
                "attention v must be [tokens, kv_heads, dim], got {}",
                v.shape
            )
        };
        if kd != head_dim || lv != lk || vh != kv_heads || kv_heads == 0 || heads % kv_heads != 0 {
            shape_err!(
                "attention shapes q {} k {} v {} do not fit (heads must be a multiple of kv heads)",
                q.shape,
                k.shape,
                v.shape
            );
        }
        let dims = AttentionDims {
            lq,
            lk,
            heads,
            kv_heads,
            head_dim,
            v_dim,
            scale,
        };
        let (qs, ks) = same_device("attention", q, k)?;
        let (_, vs) = same_device("attention", q, v)?;
        let spec = match mask {
            AttentionMask::None => MaskSpec::None,
            AttentionMask::Causal { offset } => {
                if offset + lq != lk {
                    shape_err!("causal attention: {offset} cached keys + {lq} queries ≠ {lk} keys");
                }
                MaskSpec::Causal { offset }
            }
            AttentionMask::Segments(s) => {
                if lq != lk || s.iter().sum::<usize>() != lq {
                    shape_err!(
                        "segment attention: segments {s:?} must cover all {lq} tokens of q and k"
                    );
                }
                MaskSpec::Segments(s)
            }
            AttentionMask::Visible(m) => {
                if m.dims() != [lq, lk] {
                    shape_err!("attention mask must be [{lq}, {lk}], got {}", m.shape);
                }
                MaskSpec::Visible(&m.storage)
            }
        };
        Ok(q.wrap([lq, heads, v_dim], qs.attention(ks, vs, dims, &spec)?))
    }

    /// Depthwise causal conv1d + SiLU over x [len, channels] with weight [channels, kernel] (or
    /// [channels, 1, kernel]) and an optional state of the last `kernel` inputs [kernel, channels].
    /// Returns (output [len, channels], new state [kernel, channels]).
    pub fn causal_conv1d_silu(
        &self,
        weight: &Tensor,
        state: Option<&Tensor>,
    ) -> Result<(Tensor, Tensor)> {
        let [len, channels] = *self.dims() else {
            shape_err!(
                "causal_conv1d input must be [len, channels], got {}",
                self.shape
            )
        };
        let kernel = match *weight.dims() {
            [c, k] | [c, 1, k] if c == channels => k,
            _ => shape_err!(
                "conv weight must be [{channels}, kernel] or [{channels}, 1, kernel], got {}",
                weight.shape
            ),
        };
        if let Some(s) = state {
            if s.dims() != [kernel, channels] {
                shape_err!("conv state must be [{kernel}, {channels}], got {}", s.shape);
            }
        }
        let (x, w) = same_device("causal_conv1d", self, weight)?;
        let st = match state {
            Some(s) => Some(same_device("causal_conv1d", self, s)?.1),
            None => None,
        };
        let (y, s) = x.causal_conv1d_silu(w, st, len, channels, kernel)?;
        Ok((
            self.wrap([len, channels], y),
            self.wrap([kernel, channels], s),
        ))
    }

    /// The gated delta rule for q, k [len, k_heads, k_dim] (normalised, q scaled),
    /// v [len, v_heads, v_dim], log-decay g and beta [len, v_heads], optional state
    /// [v_heads, k_dim, v_dim]. Returns (o [len, v_heads, v_dim], final state).
    pub fn gated_delta_rule(
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        g: &Tensor,
        beta: &Tensor,
        state: Option<&Tensor>,
        mode: DeltaRuleMode,
    ) -> Result<(Tensor, Tensor)> {
        let [len, k_heads, k_dim] = *q.dims() else {
            shape_err!("delta rule q must be [len, heads, dim], got {}", q.shape)
        };
        let [lv, v_heads, v_dim] = *v.dims() else {
            shape_err!("delta rule v must be [len, heads, dim], got {}", v.shape)
        };
        if k.shape != q.shape || lv != len || k_heads == 0 || v_heads % k_heads != 0 {
            shape_err!(
                "delta rule: q {} k {} v {} (value heads must be a multiple of key heads)",
                q.shape,
                k.shape,
                v.shape
            );
        }
        if g.dims() != [len, v_heads] || beta.dims() != [len, v_heads] {
            shape_err!(
                "delta rule g {} and beta {} must be [{len}, {v_heads}]",
                g.shape,
                beta.shape
            );
        }
        if let Some(s) = state {
            if s.dims() != [v_heads, k_dim, v_dim] {
                shape_err!(
                    "delta rule state must be [{v_heads}, {k_dim}, {v_dim}], got {}",
                    s.shape
                );
            }
        }
        let dims = DeltaRuleDims {
            len,
            k_heads,
            v_heads,
            k_dim,
            v_dim,
        };
        let (qs, ks) = same_device("gated_delta_rule", q, k)?;
        let (_, vs) = same_device("gated_delta_rule", q, v)?;
        let (_, gs) = same_device("gated_delta_rule", q, g)?;
        let (_, bs) = same_device("gated_delta_rule", q, beta)?;
        let st = match state {
            Some(s) => Some(same_device("gated_delta_rule", q, s)?.1),
            None => None,
        };
        let (o, s) = qs.gated_delta_rule(ks, vs, gs, bs, st, dims, mode)?;
        Ok((
            q.wrap([len, v_heads, v_dim], o),
            q.wrap([v_heads, k_dim, v_dim], s),
        ))
    }

    /// Rows `ids` of a [rows, width] table (an embedding lookup), as f32. Ids are checked.
    pub fn embedding(&self, ids: &[u32]) -> Result<Tensor> {
        let [rows, width] = *self.dims() else {
            shape_err!("embedding table must be [rows, width], got {}", self.shape)
        };
        if let Some(bad) = ids.iter().find(|&&i| i as usize >= rows) {
            return Err(Error::Input(format!(
                "token id {bad} is out of range: the embedding has {rows} rows (vocab size {rows})"
            )));
        }
        let idx: Vec<usize> = ids.iter().map(|&i| i as usize).collect();
        dispatch!(self, s => Ok(self.wrap([ids.len(), width], s.index_select_rows(&idx, width)?)))
    }

    /// Copy of self [n, width] with rows `rows[i]` replaced by row i of `src` [rows.len(), width].
    pub fn scatter_rows(&self, rows: &[usize], src: &Tensor) -> Result<Tensor> {
        let [n, width] = *self.dims() else {
            shape_err!(
                "scatter_rows target must be [rows, width], got {}",
                self.shape
            )
        };
        if src.dims() != [rows.len(), width] {
            shape_err!(
                "scatter_rows: source {} must be [{}, {width}]",
                src.shape,
                rows.len()
            );
        }
        if let Some(r) = rows.iter().find(|&&r| r >= n) {
            shape_err!("scatter_rows: row {r} is outside the {n} target rows");
        }
        let (t, s) = same_device("scatter_rows", self, src)?;
        Ok(self.wrap([n, width], t.scatter_rows(rows, s, width)?))
    }

    /// Reorders the dimensions (a copy): output dim i is input dim `perm[i]`.
    pub fn permute(&self, perm: &[usize]) -> Result<Tensor> {
        let rank = self.shape.rank();
        let mut seen = vec![false; rank];
        if perm.len() != rank
            || perm
                .iter()
                .any(|&p| p >= rank || std::mem::replace(&mut seen[p], true))
        {
            shape_err!(
                "permute {perm:?} is not a permutation of the {rank} dims of {}",
                self.shape
            );
        }
        let dims: Vec<usize> = perm.iter().map(|&p| self.dims()[p]).collect();
        dispatch!(self, s => Ok(self.wrap(dims, s.permute(self.dims(), perm)?)))
    }

    /// Swaps two dimensions (a copy).
    pub fn transpose(&self, a: usize, b: usize) -> Result<Tensor> {
        let mut perm: Vec<usize> = (0..self.shape.rank()).collect();
        if a >= perm.len() || b >= perm.len() {
            shape_err!("transpose({a}, {b}) of {}", self.shape);
        }
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// Elements [start, start+len) along `dim`.
    pub fn narrow(&self, dim: usize, start: usize, len: usize) -> Result<Tensor> {
        let dims = self.dims();
        if dim >= dims.len() || start + len > dims[dim] {
            shape_err!(
                "narrow(dim {dim}, {start}..{}) is outside {}",
                start + len,
                self.shape
            );
        }
        let inner: usize = dims[dim + 1..].iter().product();
        let mut out = dims.to_vec();
        out[dim] = len;
        dispatch!(self, s => Ok(self.wrap(out, s.narrow_last(dims[dim] * inner, start * inner, len * inner)?)))
    }

    /// Concatenates tensors along `dim`; all other dims must agree.
    pub fn cat(parts: &[&Tensor], dim: usize) -> Result<Tensor> {
        let Some(first) = parts.first() else {
            shape_err!("cat of no tensors")
        };
        let rank = first.shape.rank();
        if dim >= rank {
            shape_err!("cat along dim {dim} of rank-{rank} tensors");
        }
        for p in parts {
            let ok = p.shape.rank() == rank
                && (0..rank).all(|i| i == dim || p.dims()[i] == first.dims()[i]);
            if !ok {
                shape_err!(
                    "cat along dim {dim}: {} does not match {}",
                    p.shape,
                    first.shape
                );
            }
        }
        let inner: usize = first.dims()[dim + 1..].iter().product();
        let mut out = first.dims().to_vec();
        out[dim] = parts.iter().map(|p| p.dims()[dim]).sum();
        let storages = parts
            .iter()
            .map(|p| same_device("cat", first, p).map(|(_, s)| s))
            .collect::<Result<Vec<_>>>()?;
        let s = if dim == 0 {
            CpuStorage::cat_rows(&storages)?
        } else {
            let row_lens: Vec<usize> = parts.iter().map(|p| p.dims()[dim] * inner).collect();
            CpuStorage::cat_last(&storages, &row_lens)?
        };
        Ok(first.wrap(out, s))
    }

    /// Max |a − b| over all elements (both copied to the host as f32); shapes must match.
    pub fn max_abs_diff(&self, other: &Tensor) -> Result<f32> {
        if self.shape != other.shape {
            shape_err!("max_abs_diff of {} and {}", self.shape, other.shape);
        }
        let (a, b) = (self.to_vec_f32()?, other.to_vec_f32()?);
        Ok(a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max))
    }
}
