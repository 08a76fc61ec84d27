//! [`Tensor`]: an immutable, contiguous, row-major array on a [`Device`]. Ops validate shapes here
//! (naming them in errors) and hand the storage to [`Storage`], which dispatches to the backend
//! the operands live on; no backend is named here.

use crate::backend::{
    AttentionDims, BinaryOp, DeltaRuleDims, DeltaRuleMode, MaskSpec, MatmulDims, NormOp, Storage,
    UnaryOp,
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

fn check_len(shape: &Shape, len: usize) -> Result<()> {
    if shape.elem_count() != len {
        shape_err!("{len} elements cannot have shape {shape}");
    }
    Ok(())
}

impl Tensor {
    fn new(shape: impl Into<Shape>, storage: Storage) -> Tensor {
        Tensor {
            shape: shape.into(),
            storage: Arc::new(storage),
        }
    }

    /// A result of the same shape as `self`.
    fn same_shape(&self, storage: Storage) -> Tensor {
        Tensor::new(self.shape.clone(), storage)
    }

    /// A tensor from f32 data (row-major) with the given shape.
    pub fn from_f32(data: Vec<f32>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let shape = shape.into();
        check_len(&shape, data.len())?;
        Ok(Tensor::new(shape, Storage::from_f32(data, device)?))
    }

    /// A tensor from bf16 data (stored weights).
    pub fn from_bf16(data: Vec<bf16>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let shape = shape.into();
        check_len(&shape, data.len())?;
        Ok(Tensor::new(shape, Storage::from_bf16(data, device)?))
    }

    /// A tensor from i64 data (ids, positions).
    pub fn from_i64(data: Vec<i64>, shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let shape = shape.into();
        check_len(&shape, data.len())?;
        Ok(Tensor::new(shape, Storage::from_i64(data, device)?))
    }

    /// An f32 tensor of zeros.
    pub fn zeros(shape: impl Into<Shape>, device: &Device) -> Result<Tensor> {
        let shape = shape.into();
        let storage = Storage::zeros(shape.elem_count(), device)?;
        Ok(Tensor::new(shape, storage))
    }

    /// The placeholder of weight `name` that could not be loaded: the expected shape, no data
    /// (`backend::storage::AbsentWeight`). Ops that read it fail with [`Error::AbsentWeight`].
    pub(crate) fn absent_weight(
        name: &str,
        shape: impl Into<Shape>,
        dtype: DType,
        device: Device,
    ) -> Tensor {
        Tensor::new(shape, Storage::absent(name, device, dtype))
    }

    /// Bytes of data the storage holds (shared with clones and reshapes; 0 for a placeholder).
    #[cfg(test)]
    pub(crate) fn storage_bytes(&self) -> usize {
        self.storage.size_in_bytes()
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
        self.storage.to_f32_vec()
    }

    /// Copies i64 data to the host.
    pub fn to_vec_i64(&self) -> Result<Vec<i64>> {
        self.storage.to_i64_vec()
    }

    /// Converts the element type (f32 ↔ bf16; anything → f32).
    pub fn to_dtype(&self, dtype: DType) -> Result<Tensor> {
        Ok(self.same_shape(self.storage.to_dtype(dtype)?))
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
        if let Some(b) = bias.filter(|b| b.dims() != [n]) {
            shape_err!("linear bias must be [{n}], got {}", b.shape)
        }
        let y = self.storage.linear(
            &weight.storage,
            bias.map(|b| &*b.storage),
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
        Ok(Tensor::new(dims, y))
    }

    fn linear_weight_dims(&self, op: &str) -> Result<(usize, usize)> {
        match *self.dims() {
            [n, k] => Ok((n, k)),
            _ => shape_err!("{op}: a Linear weight is [out, in], got {}", self.shape),
        }
    }

    /// This Linear weight [N, K] in the form its backend computes [`Tensor::linear`] fastest
    /// with, once at load (`nn::Linear::load`): on the CPU, the packed panel layout of its GEMM
    /// kernel where that beats faer for the shape (the result then holds the only copy: drop
    /// `self` to free the row-major one), else the same tensor.
    pub fn prepare_linear_weight(&self) -> Result<Tensor> {
        let (n, k) = self.linear_weight_dims("prepare_linear_weight")?;
        Ok(match self.storage.prepare_linear_weight(n, k)? {
            Some(prepared) => self.same_shape(prepared),
            None => self.clone(),
        })
    }

    /// [`Tensor::prepare_linear_weight`] for the bf16 fast mode: where the backend computes
    /// this weight's products in bf16 (on the CPU: AMX-BF16, AVX-512-BF16 or a portable kernel,
    /// x rounded to bf16 per product, f32 accumulation), the weight in that form, stored bf16;
    /// elsewhere what `prepare_linear_weight` gives.
    pub fn prepare_linear_weight_bf16(&self) -> Result<Tensor> {
        let (n, k) = self.linear_weight_dims("prepare_linear_weight_bf16")?;
        match self.storage.prepare_linear_weight_bf16(n, k)? {
            Some(prepared) => Ok(self.same_shape(prepared)),
            None => self.prepare_linear_weight(),
        }
    }

    /// Whether products through this Linear weight compute in bf16 (the fast mode's packing).
    pub fn computes_in_bf16(&self) -> bool {
        self.storage.computes_in_bf16()
    }

    /// A hook for tests and benchmarks of the CPU backend's packed GEMM: this Linear weight
    /// [N, K] (f32 or bf16) in the packed panel layout whatever its shape (model code calls
    /// [`Tensor::prepare_linear_weight`]). `linear`, `matmul_t` with the weight shared,
    /// `embedding` (row gathers), `to_vec_f32` and `to_dtype` (which unpack) read it; every other
    /// op returns [`Error::PackedWeight`]. Other devices: [`Error::Unsupported`].
    pub fn pack_for_cpu_linear(&self) -> Result<Tensor> {
        let (n, k) = self.linear_weight_dims("pack_for_cpu_linear")?;
        Ok(self.same_shape(self.storage.pack_for_cpu_linear(n, k)?))
    }

    /// Whether this tensor is a weight in the CPU backend's packed panel layout.
    pub fn is_packed_for_linear(&self) -> bool {
        self.storage.is_packed_for_linear()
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
        let c = self.storage.matmul(
            &rhs.storage,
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
        Ok(Tensor::new(dims, c))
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
        Ok(self.same_shape(self.storage.unary(op)?))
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
        Ok(self.same_shape(self.storage.binary(&rhs.storage, op)?))
    }
    /// self + rhs, rhs equal to self's shape or to its trailing dimensions.
    pub fn add(&self, rhs: &Tensor) -> Result<Tensor> {
        self.binary(rhs, BinaryOp::Add)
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
        Ok(self.same_shape(self.storage.norm(
            NormOp::Rms { eps },
            self.shape.last(),
            Some(&weight.storage),
            None,
        )?))
    }

    /// LayerNorm over the last dim with weight and bias.
    pub fn layer_norm(&self, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
        self.check_row_param("layer_norm weight", weight)?;
        self.check_row_param("layer_norm bias", bias)?;
        Ok(self.same_shape(self.storage.norm(
            NormOp::Layer { eps },
            self.shape.last(),
            Some(&weight.storage),
            Some(&bias.storage),
        )?))
    }

    /// x·rsqrt(Σx²+eps) over the last dim.
    pub fn l2_norm(&self, eps: f32) -> Result<Tensor> {
        let y = self
            .storage
            .norm(NormOp::L2 { eps }, self.shape.last(), None, None)?;
        Ok(self.same_shape(y))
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
        let y =
            self.storage
                .gated_rms_norm(&gate.storage, &weight.storage, eps, self.shape.last())?;
        Ok(self.same_shape(y))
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
        let y = self
            .storage
            .rope(&cos.storage, &sin.storage, t, h, d, rotary_dim)?;
        Ok(self.same_shape(y))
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
                MaskSpec::Visible(&*m.storage)
            }
        };
        let out = q.storage.attention(&k.storage, &v.storage, dims, &spec)?;
        Ok(Tensor::new([lq, heads, v_dim], out))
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
        let (y, s) = self.storage.causal_conv1d_silu(
            &weight.storage,
            state.map(|s| &*s.storage),
            len,
            channels,
            kernel,
        )?;
        Ok((
            Tensor::new([len, channels], y),
            Tensor::new([kernel, channels], s),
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
        let (o, s) = q.storage.gated_delta_rule(
            &k.storage,
            &v.storage,
            &g.storage,
            &beta.storage,
            state.map(|s| &*s.storage),
            dims,
            mode,
        )?;
        Ok((
            Tensor::new([len, v_heads, v_dim], o),
            Tensor::new([v_heads, k_dim, v_dim], s),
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
        let rows = self.storage.index_select_rows(&idx, width)?;
        Ok(Tensor::new([ids.len(), width], rows))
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
        let out = self.storage.scatter_rows(rows, &src.storage, width)?;
        Ok(Tensor::new([n, width], out))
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
        Ok(Tensor::new(dims, self.storage.permute(self.dims(), perm)?))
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
        let s = self
            .storage
            .narrow_last(dims[dim] * inner, start * inner, len * inner)?;
        Ok(Tensor::new(out, s))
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
        let rest: Vec<&Storage> = parts[1..].iter().map(|p| &*p.storage).collect();
        let s = if dim == 0 {
            first.storage.cat_rows(&rest)?
        } else {
            let row_lens: Vec<usize> = parts.iter().map(|p| p.dims()[dim] * inner).collect();
            first.storage.cat_last(&rest, &row_lens)?
        };
        Ok(Tensor::new(out, s))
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
