//! The CPU backend: host vectors, faer GEMM, rayon loops. One file per op family.

mod attention;
mod conv;
mod delta_rule;
mod elementwise;
mod fastmath;
mod gemm;
mod norm;
pub(crate) mod packed_gemm;
pub(crate) mod peak;
mod rope;

use crate::backend::{
    AttentionDims, BackendStorage, BinaryOp, DeltaRuleDims, DeltaRuleMode, MaskSpec, MatmulDims,
    NormOp, Storage, UnaryOp,
};
use crate::{DType, Device, Error, Result};
pub(crate) use fastmath::dispatch;
use half::bf16;
use packed_gemm::PackedWeight;
use rayon::prelude::*;

/// Host storage of one tensor.
#[derive(Debug, Clone)]
pub(crate) enum CpuStorage {
    F32(Vec<f32>),
    BF16(Vec<bf16>),
    I64(Vec<i64>),
    /// A Linear weight [N, K] in the panel layout of [`packed_gemm`]: only `linear` (and
    /// unpacking: `to_f32_vec`, `to_dtype`, row gathers) can read it.
    Packed(PackedWeight),
}

impl CpuStorage {
    /// The f32 data, or a dtype error naming the op.
    pub(crate) fn f32(&self, op: &'static str) -> Result<&[f32]> {
        match self {
            CpuStorage::F32(v) => Ok(v),
            CpuStorage::Packed(_) => Err(Error::PackedWeight { op }),
            other => Err(Error::DType {
                op,
                expected: "f32",
                found: other.dtype(),
            }),
        }
    }

    /// Whether this is a weight packed for bf16 compute.
    pub(crate) fn computes_in_bf16(&self) -> bool {
        matches!(self, CpuStorage::Packed(p) if p.computes_in_bf16())
    }

    /// This [n, k] weight rounded to bf16 (when f32) and packed for the bf16-compute kernels.
    pub(crate) fn pack_for_bf16_linear(&self, n: usize, k: usize) -> Result<CpuStorage> {
        let rounded;
        let w: &[bf16] = match self {
            CpuStorage::BF16(v) => v,
            CpuStorage::F32(v) => {
                rounded = v.iter().map(|&x| bf16::from_f32(x)).collect::<Vec<_>>();
                &rounded
            }
            CpuStorage::Packed(p) => {
                rounded = p.to_bf16_row_major().unwrap_or_else(|| {
                    p.to_f32_row_major()
                        .iter()
                        .map(|&x| bf16::from_f32(x))
                        .collect()
                });
                &rounded
            }
            CpuStorage::I64(_) => {
                return Err(Error::DType {
                    op: "pack_for_bf16_linear",
                    expected: "f32 or bf16",
                    found: DType::I64,
                })
            }
        };
        Ok(CpuStorage::Packed(PackedWeight::for_bf16_compute(w, n, k)?))
    }

    /// Whether this is a weight in the packed layout.
    pub(crate) fn is_packed(&self) -> bool {
        matches!(self, CpuStorage::Packed(_))
    }

    /// Bytes of data held.
    #[cfg(test)]
    pub(crate) fn size_in_bytes(&self) -> usize {
        match self {
            CpuStorage::F32(v) => std::mem::size_of_val(v.as_slice()),
            CpuStorage::BF16(v) => std::mem::size_of_val(v.as_slice()),
            CpuStorage::I64(v) => std::mem::size_of_val(v.as_slice()),
            CpuStorage::Packed(p) => p.size_in_bytes(),
        }
    }

    /// This [n, k] weight in the packed layout (already packed: a copy).
    pub(crate) fn pack_for_linear(&self, n: usize, k: usize) -> Result<CpuStorage> {
        Ok(CpuStorage::Packed(match self {
            CpuStorage::F32(v) => PackedWeight::from_f32(v, n, k)?,
            CpuStorage::BF16(v) => PackedWeight::from_bf16(v, n, k)?,
            CpuStorage::Packed(p) => p.clone(),
            CpuStorage::I64(_) => {
                return Err(Error::DType {
                    op: "pack_for_linear",
                    expected: "f32 or bf16",
                    found: DType::I64,
                })
            }
        }))
    }
}

fn bf16_to_f32(v: &[bf16]) -> Vec<f32> {
    use half::slice::HalfFloatSliceExt;
    let mut out = vec![0.0f32; v.len()];
    v.convert_to_f32_slice(&mut out);
    out
}

impl BackendStorage for CpuStorage {
    fn into_storage(self) -> Storage {
        Storage::Cpu(self)
    }

    fn from_storage(storage: &Storage) -> Option<&Self> {
        match storage {
            Storage::Cpu(s) => Some(s),
            _ => None,
        }
    }

    fn device(&self) -> Device {
        Device::Cpu
    }

    fn dtype(&self) -> DType {
        match self {
            CpuStorage::F32(_) => DType::F32,
            CpuStorage::BF16(_) => DType::BF16,
            CpuStorage::I64(_) => DType::I64,
            CpuStorage::Packed(p) => p.dtype(),
        }
    }

    fn to_f32_vec(&self) -> Result<Vec<f32>> {
        Ok(match self {
            CpuStorage::F32(v) => v.clone(),
            CpuStorage::BF16(v) => bf16_to_f32(v),
            CpuStorage::I64(v) => v.iter().map(|&x| x as f32).collect(),
            CpuStorage::Packed(p) => p.to_f32_row_major(),
        })
    }

    fn to_i64_vec(&self) -> Result<Vec<i64>> {
        match self {
            CpuStorage::I64(v) => Ok(v.clone()),
            other => Err(Error::DType {
                op: "to_i64_vec",
                expected: "i64",
                found: other.dtype(),
            }),
        }
    }

    fn to_dtype(&self, dtype: DType) -> Result<Self> {
        Ok(match (self, dtype) {
            // Unpacking gives the row-major weight back (lossless in its own dtype).
            (CpuStorage::Packed(p), DType::BF16) => match p.to_bf16_row_major() {
                Some(v) => CpuStorage::BF16(v),
                None => CpuStorage::F32(p.to_f32_row_major()).to_dtype(DType::BF16)?,
            },
            (CpuStorage::Packed(p), DType::F32) => CpuStorage::F32(p.to_f32_row_major()),
            (s, d) if s.dtype() == d => s.clone(),
            (s, DType::F32) => CpuStorage::F32(s.to_f32_vec()?),
            (CpuStorage::F32(v), DType::BF16) => {
                CpuStorage::BF16(v.iter().map(|&x| bf16::from_f32(x)).collect())
            }
            (s, d) => {
                return Err(Error::Msg(format!(
                    "no conversion from {} to {d}",
                    s.dtype()
                )))
            }
        })
    }

    /// Packs the weight where the packed kernel beats faer for its shape class (measured on the
    /// model's shapes); elsewhere, and for a weight already packed, keeps it.
    fn prepare_linear_weight(&self, n: usize, k: usize) -> Result<Option<Self>> {
        match self {
            CpuStorage::F32(_) | CpuStorage::BF16(_) if packed_gemm::is_faster_than_faer(n, k) => {
                self.pack_for_linear(n, k).map(Some)
            }
            _ => Ok(None),
        }
    }

    /// The fast mode packs every Linear weight, whatever its shape, for the bf16 kernels (a
    /// narrow one pads N to a panel, but then every product of the mode computes alike).
    fn prepare_linear_weight_bf16(&self, n: usize, k: usize) -> Result<Option<Self>> {
        match self {
            CpuStorage::F32(_) | CpuStorage::BF16(_) => self.pack_for_bf16_linear(n, k).map(Some),
            _ => Ok(None),
        }
    }

    fn matmul(&self, rhs: &Self, d: MatmulDims) -> Result<Self> {
        let a = self.f32("matmul (lhs)")?;
        if let CpuStorage::Packed(w) = rhs {
            // A packed weight is a shared [N, K] read transposed: the linear layer's product.
            if !(d.rhs_transposed && d.rhs_shared && w.n() == d.n && w.k() == d.k) {
                return Err(Error::PackedWeight { op: "matmul (a packed weight only takes x · Wᵀ with W [N, K] shared by the batch)" });
            }
            let (mk, mn) = (d.m * d.k, d.m * d.n);
            let mut c = vec![0.0f32; d.batch * mn];
            for i in 0..d.batch {
                packed_gemm::gemm_packed(
                    &a[i * mk..(i + 1) * mk],
                    d.m,
                    w,
                    &mut c[i * mn..(i + 1) * mn],
                    false,
                )?;
            }
            return Ok(CpuStorage::F32(c));
        }
        // Stored bf16 weights are widened once per call; f32 is used as is.
        let widened;
        let b: &[f32] = match rhs {
            CpuStorage::F32(v) => v,
            CpuStorage::BF16(v) => {
                widened = bf16_to_f32(v);
                &widened
            }
            other => {
                return Err(Error::DType {
                    op: "matmul (rhs)",
                    expected: "f32 or bf16",
                    found: other.dtype(),
                })
            }
        };
        let (mk, kn, mn) = (d.m * d.k, d.k * d.n, d.m * d.n);
        let mut c = vec![0.0f32; d.batch * mn];
        if d.batch == 1 {
            gemm::matmul_f32(
                &mut c,
                a,
                b,
                d.m,
                d.k,
                d.n,
                d.rhs_transposed,
                false,
                gemm::par_for(d.m, d.k, d.n),
            );
        } else {
            c.par_chunks_mut(mn.max(1)).enumerate().for_each(|(i, ci)| {
                let bi = if d.rhs_shared {
                    b
                } else {
                    &b[i * kn..(i + 1) * kn]
                };
                gemm::matmul_f32(
                    ci,
                    &a[i * mk..(i + 1) * mk],
                    bi,
                    d.m,
                    d.k,
                    d.n,
                    d.rhs_transposed,
                    false,
                    faer::Par::Seq,
                );
            });
        }
        Ok(CpuStorage::F32(c))
    }

    fn linear(&self, weight: &Self, bias: Option<&Self>, d: MatmulDims) -> Result<Self> {
        let bias = bias.map(|b| b.f32("linear (bias)")).transpose()?;
        if let (CpuStorage::Packed(w), Some(b)) = (weight, bias) {
            // The output starts as the bias rows and the products accumulate onto it (torch's
            // addmm order): no second pass over a fresh tensor.
            if w.n() != d.n || w.k() != d.k || b.len() != d.n {
                return Err(Error::Shape(format!(
                    "linear: weight [{}, {}], bias {} for [{}, {}]",
                    w.n(),
                    w.k(),
                    b.len(),
                    d.n,
                    d.k
                )));
            }
            let mut c = Vec::with_capacity(d.m * d.n);
            for _ in 0..d.m {
                c.extend_from_slice(b);
            }
            packed_gemm::gemm_packed(self.f32("linear (input)")?, d.m, w, &mut c, true)?;
            return Ok(CpuStorage::F32(c));
        }
        let mut y = self.matmul(weight, d)?;
        if let (Some(b), CpuStorage::F32(c)) = (bias, &mut y) {
            // In place on the product just made (same rounding as adding it afterwards).
            let add = |row: &mut [f32]| row.iter_mut().zip(b).for_each(|(o, &b)| *o += b);
            if c.len() >= 1 << 16 {
                c.par_chunks_mut(d.n.max(1)).for_each(add);
            } else {
                c.chunks_mut(d.n.max(1)).for_each(add);
            }
        }
        Ok(y)
    }

    fn unary(&self, op: UnaryOp) -> Result<Self> {
        Ok(CpuStorage::F32(elementwise::unary(self.f32("unary")?, op)))
    }

    fn binary(&self, rhs: &Self, op: BinaryOp) -> Result<Self> {
        Ok(CpuStorage::F32(elementwise::binary(
            self.f32("binary (lhs)")?,
            rhs.f32("binary (rhs)")?,
            op,
        )))
    }

    fn norm(
        &self,
        op: NormOp,
        row_len: usize,
        weight: Option<&Self>,
        bias: Option<&Self>,
    ) -> Result<Self> {
        let w = weight.map(|w| w.f32("norm weight")).transpose()?;
        let b = bias.map(|b| b.f32("norm bias")).transpose()?;
        Ok(CpuStorage::F32(norm::norm(
            self.f32("norm")?,
            op,
            row_len,
            w,
            b,
        )))
    }

    fn gated_rms_norm(&self, gate: &Self, weight: &Self, eps: f32, row_len: usize) -> Result<Self> {
        Ok(CpuStorage::F32(norm::gated_rms_norm(
            self.f32("gated_rms_norm")?,
            gate.f32("gated_rms_norm gate")?,
            weight.f32("gated_rms_norm weight")?,
            eps,
            row_len,
        )))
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
        Ok(CpuStorage::F32(rope::rope(
            self.f32("rope")?,
            cos.f32("rope cos")?,
            sin.f32("rope sin")?,
            tokens,
            heads,
            head_dim,
            rotary_dim,
        )))
    }

    fn attention(
        &self,
        k: &Self,
        v: &Self,
        dims: AttentionDims,
        mask: &MaskSpec<'_, Self>,
    ) -> Result<Self> {
        let (q, k, v) = (
            self.f32("attention q")?,
            k.f32("attention k")?,
            v.f32("attention v")?,
        );
        let out = match mask {
            MaskSpec::None => attention::attention(q, k, v, dims, &attention::CpuMask::None),
            MaskSpec::Causal { offset } => attention::attention(
                q,
                k,
                v,
                dims,
                &attention::CpuMask::Causal { offset: *offset },
            ),
            MaskSpec::Visible(m) => attention::attention(
                q,
                k,
                v,
                dims,
                &attention::CpuMask::Visible(m.f32("attention mask")?),
            ),
            MaskSpec::Segments(s) => attention::segment_attention(q, k, v, dims, s),
        };
        Ok(CpuStorage::F32(out))
    }

    fn causal_conv1d_silu(
        &self,
        weight: &Self,
        state: Option<&Self>,
        len: usize,
        channels: usize,
        kernel: usize,
    ) -> Result<(Self, Self)> {
        let st = state.map(|s| s.f32("conv state")).transpose()?;
        let (y, s) = conv::causal_conv1d_silu(
            self.f32("causal_conv1d")?,
            weight.f32("conv weight")?,
            st,
            len,
            channels,
            kernel,
        );
        Ok((CpuStorage::F32(y), CpuStorage::F32(s)))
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
        let st = state.map(|s| s.f32("delta rule state")).transpose()?;
        let chunk = match mode {
            DeltaRuleMode::Recurrent => None,
            DeltaRuleMode::Chunked(c) => Some(c),
        };
        let (o, s) = delta_rule::gated_delta_rule(
            self.f32("delta rule q")?,
            k.f32("delta rule k")?,
            v.f32("delta rule v")?,
            g.f32("delta rule g")?,
            beta.f32("delta rule beta")?,
            st,
            dims,
            chunk,
        );
        Ok((CpuStorage::F32(o), CpuStorage::F32(s)))
    }

    fn index_select_rows(&self, ids: &[usize], row_len: usize) -> Result<Self> {
        let mut out = vec![0.0f32; ids.len() * row_len];
        for (o, &id) in out.chunks_mut(row_len.max(1)).zip(ids) {
            let r = id * row_len..(id + 1) * row_len;
            match self {
                CpuStorage::F32(v) => o.copy_from_slice(&v[r]),
                CpuStorage::BF16(v) => o.iter_mut().zip(&v[r]).for_each(|(o, x)| *o = x.to_f32()),
                CpuStorage::Packed(p) => p.row_into(id, o),
                CpuStorage::I64(_) => {
                    return Err(Error::DType {
                        op: "index_select_rows",
                        expected: "f32 or bf16",
                        found: DType::I64,
                    })
                }
            }
        }
        Ok(CpuStorage::F32(out))
    }

    fn scatter_rows(&self, rows: &[usize], src: &Self, row_len: usize) -> Result<Self> {
        let mut out = self.f32("scatter_rows")?.to_vec();
        let src = src.f32("scatter_rows src")?;
        for (i, &r) in rows.iter().enumerate() {
            out[r * row_len..(r + 1) * row_len]
                .copy_from_slice(&src[i * row_len..(i + 1) * row_len]);
        }
        Ok(CpuStorage::F32(out))
    }

    fn permute(&self, dims: &[usize], perm: &[usize]) -> Result<Self> {
        fn go<T: Copy + Default>(src: &[T], dims: &[usize], perm: &[usize]) -> Vec<T> {
            let rank = dims.len();
            let mut strides = vec![1usize; rank];
            for i in (0..rank.saturating_sub(1)).rev() {
                strides[i] = strides[i + 1] * dims[i + 1];
            }
            let out_dims: Vec<usize> = perm.iter().map(|&p| dims[p]).collect();
            let src_strides: Vec<usize> = perm.iter().map(|&p| strides[p]).collect();
            let n: usize = dims.iter().product();
            let mut out = Vec::with_capacity(n);
            let mut idx = vec![0usize; rank];
            for _ in 0..n {
                let off: usize = idx.iter().zip(&src_strides).map(|(i, s)| i * s).sum();
                out.push(src[off]);
                for ax in (0..rank).rev() {
                    idx[ax] += 1;
                    if idx[ax] < out_dims[ax] {
                        break;
                    }
                    idx[ax] = 0;
                }
            }
            out
        }
        Ok(match self {
            CpuStorage::F32(v) => CpuStorage::F32(go(v, dims, perm)),
            CpuStorage::BF16(v) => CpuStorage::BF16(go(v, dims, perm)),
            CpuStorage::I64(v) => CpuStorage::I64(go(v, dims, perm)),
            CpuStorage::Packed(_) => return Err(Error::PackedWeight { op: "permute" }),
        })
    }

    fn narrow_last(&self, row_len: usize, start: usize, len: usize) -> Result<Self> {
        fn go<T: Copy>(v: &[T], row_len: usize, start: usize, len: usize) -> Vec<T> {
            let rows = v.len().checked_div(row_len).unwrap_or(0);
            let mut out = Vec::with_capacity(rows * len);
            for r in 0..rows {
                out.extend_from_slice(&v[r * row_len + start..r * row_len + start + len]);
            }
            out
        }
        Ok(match self {
            CpuStorage::F32(v) => CpuStorage::F32(go(v, row_len, start, len)),
            CpuStorage::BF16(v) => CpuStorage::BF16(go(v, row_len, start, len)),
            CpuStorage::I64(v) => CpuStorage::I64(go(v, row_len, start, len)),
            CpuStorage::Packed(_) => return Err(Error::PackedWeight { op: "narrow" }),
        })
    }

    fn cat_last(&self, rest: &[&Self], row_lens: &[usize]) -> Result<Self> {
        let slices = std::iter::once(self)
            .chain(rest.iter().copied())
            .map(|p| p.f32("cat"))
            .collect::<Result<Vec<_>>>()?;
        let rows = match (slices.first(), row_lens.first()) {
            (Some(s), Some(&l)) if l > 0 => s.len() / l,
            _ => 0,
        };
        let total: usize = row_lens.iter().sum();
        let mut out = Vec::with_capacity(rows * total);
        for r in 0..rows {
            for (s, &l) in slices.iter().zip(row_lens) {
                out.extend_from_slice(&s[r * l..(r + 1) * l]);
            }
        }
        Ok(CpuStorage::F32(out))
    }

    fn cat_rows(&self, rest: &[&Self]) -> Result<Self> {
        let parts = std::iter::once(self).chain(rest.iter().copied());
        match self {
            CpuStorage::I64(_) => {
                let mut out = Vec::new();
                for p in parts {
                    out.extend_from_slice(&p.to_i64_vec()?);
                }
                Ok(CpuStorage::I64(out))
            }
            _ => {
                let mut out = Vec::new();
                for p in parts {
                    out.extend_from_slice(p.f32("cat")?);
                }
                Ok(CpuStorage::F32(out))
            }
        }
    }
}
