//! Each fused kernel against its plain reference (`backend::reference`), on every compiled
//! backend with that backend's error budget per op, on shapes that expose layout bugs: unequal
//! head counts, Dk ≠ Dv, sequences across several chunks.

mod common;

use common::{assert_close, for_each_backend, Rng};
use internvla_model::backend::reference;
use internvla_model::{AttentionMask, DeltaRuleMode, Device, Tensor};

/// An f32 tensor on `device`.
fn t(data: Vec<f32>, shape: &[usize], device: &Device) -> Tensor {
    common::tensor(data, shape, device)
}

for_each_backend! {
    /// `linear` (x · Wᵀ) and `matmul` at shapes below, at and above the GEMM's blocking.
    fn linear_and_matmul(device, budget) budget { cpu: 1e-4, wgpu: 1e-4 } {
        let mut rng = Rng::new(1);
        for &(m, k, n) in &[(1, 7, 5), (13, 64, 33), (100, 96, 130), (300, 128, 64)] {
            let a = rng.vec(m * k, 1.0);
            let w = rng.vec(n * k, 1.0);
            let y = t(a.clone(), &[m, k], device)
                .linear(&t(w.clone(), &[n, k], device), None)
                .unwrap();
            assert_close(
                &format!("linear {m}x{k}x{n}"),
                &y.to_vec_f32().unwrap(),
                &reference::matmul(&a, &w, m, k, n, true),
                budget,
            );
            let b = rng.vec(k * n, 1.0);
            let y = t(a.clone(), &[m, k], device)
                .matmul(&t(b.clone(), &[k, n], device))
                .unwrap();
            assert_close(
                &format!("matmul {m}x{k}x{n}"),
                &y.to_vec_f32().unwrap(),
                &reference::matmul(&a, &b, m, k, n, false),
                budget,
            );
        }
    }
}

for_each_backend! {
    /// A batched `matmul_t` (rhs transposed, one rhs per batch entry).
    fn matmul_t_batched(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let mut rng = Rng::new(10);
        let (bt, m, k, n) = (3, 5, 8, 6);
        let a = rng.vec(bt * m * k, 1.0);
        let b = rng.vec(bt * n * k, 1.0);
        let y = t(a.clone(), &[bt, m, k], device)
            .matmul_t(&t(b.clone(), &[bt, n, k], device))
            .unwrap()
            .to_vec_f32()
            .unwrap();
        for i in 0..bt {
            let want = reference::matmul(
                &a[i * m * k..(i + 1) * m * k],
                &b[i * n * k..(i + 1) * n * k],
                m,
                k,
                n,
                true,
            );
            assert_close(
                "batched matmul_t",
                &y[i * m * n..(i + 1) * m * n],
                &want,
                budget,
            );
        }
    }
}

for_each_backend! {
    /// `linear` with a bf16 weight computes with its widened values.
    fn linear_bf16_weight(device, budget) budget { cpu: 1e-4, wgpu: 1e-4 } {
        let mut rng = Rng::new(2);
        let (m, k, n) = (9, 40, 17);
        let x = rng.vec(m * k, 1.0);
        let w: Vec<half::bf16> = rng
            .vec(n * k, 1.0)
            .into_iter()
            .map(half::bf16::from_f32)
            .collect();
        let wf: Vec<f32> = w.iter().map(|v| v.to_f32()).collect();
        let y = t(x.clone(), &[m, k], device)
            .linear(&Tensor::from_bf16(w, vec![n, k], device).unwrap(), None)
            .unwrap();
        assert_close(
            "bf16 linear",
            &y.to_vec_f32().unwrap(),
            &reference::matmul(&x, &wf, m, k, n, true),
            budget,
        );
    }
}

fn delta_rule_inputs(
    rng: &mut Rng,
    len: usize,
    hk: usize,
    hv: usize,
    dk: usize,
    dv: usize,
    device: &Device,
) -> [Tensor; 5] {
    let t = |data, shape: &[usize]| t(data, shape, device);
    let q = t(rng.vec(len * hk * dk, 1.0), &[len, hk, dk])
        .l2_norm(1e-6)
        .unwrap()
        .affine(1.0 / (dk as f32).sqrt(), 0.0)
        .unwrap();
    let k = t(rng.vec(len * hk * dk, 1.0), &[len, hk, dk])
        .l2_norm(1e-6)
        .unwrap();
    let v = t(rng.vec(len * hv * dv, 1.0), &[len, hv, dv]);
    // Log-decays in (−2, 0], betas in (0, 1): the ranges the model produces.
    let g = t(
        (0..len * hv).map(|_| rng.uniform(-2.0, 0.0)).collect(),
        &[len, hv],
    );
    let beta = t(
        (0..len * hv).map(|_| rng.uniform(0.0, 1.0)).collect(),
        &[len, hv],
    );
    [q, k, v, g, beta]
}

for_each_backend! {
    /// The gated delta rule, recurrent and chunked, against its defining recurrence.
    fn delta_rule(device, budget) budget { cpu: 2e-5, wgpu: 2e-5 } {
        let mut rng = Rng::new(3);
        // Hk ≠ Hv (ratio 3), Dk ≠ Dv, lengths below, at and across chunk boundaries.
        for &(len, hk, hv, dk, dv) in &[
            (1, 1, 1, 4, 4),
            (12, 2, 6, 8, 12),
            (64, 2, 4, 16, 24),
            (150, 2, 4, 16, 24),
            (200, 1, 3, 12, 8),
        ] {
            let [q, k, v, g, beta] = delta_rule_inputs(&mut rng, len, hk, hv, dk, dv, device);
            let state0 = t(rng.vec(hv * dk * dv, 0.5), &[hv, dk, dv], device);
            let (ro, rs) = reference::gated_delta_rule(
                &q.to_vec_f32().unwrap(),
                &k.to_vec_f32().unwrap(),
                &v.to_vec_f32().unwrap(),
                &g.to_vec_f32().unwrap(),
                &beta.to_vec_f32().unwrap(),
                Some(&state0.to_vec_f32().unwrap()),
                len,
                hk,
                hv,
                dk,
                dv,
            );
            for mode in [
                DeltaRuleMode::Recurrent,
                DeltaRuleMode::Chunked(64),
                DeltaRuleMode::Chunked(16),
            ] {
                let (o, s) =
                    Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, Some(&state0), mode).unwrap();
                let what = format!("{mode:?} len {len} hk {hk} hv {hv} dk {dk} dv {dv}");
                assert_close(
                    &format!("{what} output"),
                    &o.to_vec_f32().unwrap(),
                    &ro,
                    budget,
                );
                assert_close(
                    &format!("{what} state"),
                    &s.to_vec_f32().unwrap(),
                    &rs,
                    budget,
                );
            }
        }
    }
}

for_each_backend! {
    /// Chunked against recurrent at Qwen3.5-2B's head shape (128, 150 tokens); the CPU budget
    /// is issue 2's: ≤ 1e-5.
    fn delta_rule_chunked_vs_recurrent_2b(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let mut rng = Rng::new(4);
        let [q, k, v, g, beta] = delta_rule_inputs(&mut rng, 150, 4, 4, 128, 128, device);
        let (o1, s1) =
            Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, DeltaRuleMode::Recurrent)
                .unwrap();
        let (o2, s2) =
            Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, DeltaRuleMode::Chunked(64))
                .unwrap();
        assert_close(
            "chunked vs recurrent output",
            &o2.to_vec_f32().unwrap(),
            &o1.to_vec_f32().unwrap(),
            budget,
        );
        assert_close(
            "chunked vs recurrent state",
            &s2.to_vec_f32().unwrap(),
            &s1.to_vec_f32().unwrap(),
            budget,
        );
    }
}

for_each_backend! {
    /// The chunked rule under strong decay. Per-token log-decays down to −20 (A up to 16, as the
    /// fixtures draw A_log): the cumulative decay inside a chunk reaches −10³, where an f32
    /// cumsum loses 1e-4 relative accuracy.
    fn delta_rule_strong_decay(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let mut rng = Rng::new(8);
        let (len, hk, hv, dk, dv) = (160, 2, 6, 8, 12);
        let [q, k, v, _, beta] = delta_rule_inputs(&mut rng, len, hk, hv, dk, dv, device);
        let g = t(
            (0..len * hv).map(|_| rng.uniform(-20.0, 0.0)).collect(),
            &[len, hv],
            device,
        );
        let (ro, rs) = reference::gated_delta_rule(
            &q.to_vec_f32().unwrap(),
            &k.to_vec_f32().unwrap(),
            &v.to_vec_f32().unwrap(),
            &g.to_vec_f32().unwrap(),
            &beta.to_vec_f32().unwrap(),
            None,
            len,
            hk,
            hv,
            dk,
            dv,
        );
        let (o, s) =
            Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, DeltaRuleMode::Chunked(64))
                .unwrap();
        assert_close(
            "strong-decay chunked output",
            &o.to_vec_f32().unwrap(),
            &ro,
            budget,
        );
        assert_close(
            "strong-decay chunked state",
            &s.to_vec_f32().unwrap(),
            &rs,
            budget,
        );
    }
}

/// The thread's MXCSR (SSE control and status register).
#[cfg(target_arch = "x86_64")]
fn mxcsr() -> u32 {
    let mut value = 0u32;
    // SAFETY: stmxcsr stores the 4-byte register into `value` and changes nothing else.
    unsafe {
        std::arch::asm!("stmxcsr [{}]", in(reg) &mut value, options(nostack, preserves_flags))
    };
    value
}

/// The CPU delta rule flushes denormals to zero while it runs (see `backend/cpu/delta_rule.rs`);
/// the calling thread and every worker must get their floating-point mode back unchanged, or
/// all later f32 code on them would silently flush too. (CPU only: it is about the host's MXCSR.)
#[cfg(target_arch = "x86_64")]
#[test]
fn delta_rule_leaves_the_floating_point_mode_as_it_was() {
    const FLUSH_BITS: u32 = 0x8040;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        let before = rayon::broadcast(|_| mxcsr() & !0x3f); // ignore the sticky exception flags
        assert!(
            before.iter().all(|m| m & FLUSH_BITS == 0),
            "workers start in the default mode: {before:x?}"
        );
        let mut rng = Rng::new(9);
        let [q, k, v, _, beta] = delta_rule_inputs(&mut rng, 130, 2, 4, 16, 8, &Device::Cpu);
        let g = t(
            (0..130 * 4).map(|_| rng.uniform(-20.0, 0.0)).collect(),
            &[130, 4],
            &Device::Cpu,
        );
        for mode in [DeltaRuleMode::Recurrent, DeltaRuleMode::Chunked(64)] {
            Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, mode).unwrap();
            let after = rayon::broadcast(|_| mxcsr() & !0x3f);
            assert_eq!(after, before, "{mode:?}: MXCSR changed on a worker");
        }
    });
}

for_each_backend! {
    /// Grouped-query attention (6 heads on 2 kv heads, Dk ≠ Dv) under every mask kind.
    fn attention_gqa(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let t = |data, shape: &[usize]| t(data, shape, device);
        let mut rng = Rng::new(5);
        let (heads, kv, d, dv) = (6, 2, 16, 12);
        for &(lq, lk) in &[(1, 1), (7, 7), (5, 12), (70, 70)] {
            let q = rng.vec(lq * heads * d, 1.0);
            let k = rng.vec(lk * kv * d, 1.0);
            let v = rng.vec(lk * kv * dv, 1.0);
            let (qt, kt, vt) = (
                t(q.clone(), &[lq, heads, d]),
                t(k.clone(), &[lk, kv, d]),
                t(v.clone(), &[lk, kv, dv]),
            );
            let scale = 0.3;
            let offset = lk - lq;
            let got =
                Tensor::attention(&qt, &kt, &vt, AttentionMask::Causal { offset }, scale).unwrap();
            let want = reference::attention(&q, &k, &v, lq, lk, heads, kv, d, dv, scale, |i, j| {
                j <= offset + i
            });
            assert_close(
                &format!("causal attention {lq}x{lk}"),
                &got.to_vec_f32().unwrap(),
                &want,
                budget,
            );
            let got = Tensor::attention(&qt, &kt, &vt, AttentionMask::None, scale).unwrap();
            let want =
                reference::attention(&q, &k, &v, lq, lk, heads, kv, d, dv, scale, |_, _| true);
            assert_close("full attention", &got.to_vec_f32().unwrap(), &want, budget);
            let vis: Vec<f32> = (0..lq * lk)
                .map(|i| {
                    if (i * 7) % 3 == 0 || i % lk == 0 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let mask = t(vis.clone(), &[lq, lk]);
            let got =
                Tensor::attention(&qt, &kt, &vt, AttentionMask::Visible(&mask), scale).unwrap();
            let want = reference::attention(&q, &k, &v, lq, lk, heads, kv, d, dv, scale, |i, j| {
                vis[i * lk + j] != 0.0
            });
            assert_close(
                "explicit-mask attention",
                &got.to_vec_f32().unwrap(),
                &want,
                budget,
            );
        }
        // Segments: block diagonal.
        let (l, segs) = (9, [4usize, 5]);
        let q = rng.vec(l * heads * d, 1.0);
        let k = rng.vec(l * kv * d, 1.0);
        let v = rng.vec(l * kv * dv, 1.0);
        let got = Tensor::attention(
            &t(q.clone(), &[l, heads, d]),
            &t(k.clone(), &[l, kv, d]),
            &t(v.clone(), &[l, kv, dv]),
            AttentionMask::Segments(&segs),
            0.25,
        )
        .unwrap();
        let want = reference::attention(&q, &k, &v, l, l, heads, kv, d, dv, 0.25, |i, j| {
            (i < 4) == (j < 4)
        });
        assert_close(
            "segment attention",
            &got.to_vec_f32().unwrap(),
            &want,
            budget,
        );
    }
}

for_each_backend! {
    /// The depthwise causal conv + SiLU, and its continuation from a carried state.
    fn causal_conv1d(device, budget) budget { cpu: 1e-6, wgpu: 1e-6 } {
        let t = |data, shape: &[usize]| t(data, shape, device);
        let mut rng = Rng::new(6);
        for &(len, c, kernel) in &[(1, 5, 4), (10, 7, 4), (33, 16, 3), (2, 3, 4)] {
            let x = rng.vec(len * c, 1.0);
            let w = rng.vec(c * kernel, 0.5);
            let (y, _) = t(x.clone(), &[len, c])
                .causal_conv1d_silu(&t(w.clone(), &[c, kernel]), None)
                .unwrap();
            assert_close(
                "conv",
                &y.to_vec_f32().unwrap(),
                &reference::causal_conv1d_silu(&x, &w, len, c, kernel),
                budget,
            );
            // Splitting the sequence and carrying the state gives the same output.
            if len > 3 {
                let split = len / 2;
                let wt = t(w.clone(), &[c, kernel]);
                let (y1, s1) = t(x[..split * c].to_vec(), &[split, c])
                    .causal_conv1d_silu(&wt, None)
                    .unwrap();
                let (y2, _) = t(x[split * c..].to_vec(), &[len - split, c])
                    .causal_conv1d_silu(&wt, Some(&s1))
                    .unwrap();
                let mut both = y1.to_vec_f32().unwrap();
                both.extend(y2.to_vec_f32().unwrap());
                assert_close("conv continued", &both, &y.to_vec_f32().unwrap(), budget);
            }
        }
    }
}

for_each_backend! {
    /// RMSNorm against its formula.
    fn rms_norm(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let t = |data, shape: &[usize]| t(data, shape, device);
        let mut rng = Rng::new(7);
        let (rows, n) = (5, 24);
        let x = rng.vec(rows * n, 2.0);
        let w = rng.vec(n, 1.0);
        let xt = t(x.clone(), &[rows, n]);
        let got = xt
            .rms_norm(&t(w.clone(), &[n]), 1e-6)
            .unwrap()
            .to_vec_f32()
            .unwrap();
        let mut want = vec![0.0; rows * n];
        for r in 0..rows {
            let row = &x[r * n..(r + 1) * n];
            let ms: f32 = row.iter().map(|v| v * v).sum::<f32>() / n as f32;
            for i in 0..n {
                want[r * n + i] = row[i] / (ms + 1e-6).sqrt() * w[i];
            }
        }
        assert_close("rms_norm", &got, &want, budget);
    }
}

for_each_backend! {
    /// RoPE: rotating by angle a then by −a is the identity on the rotary dims; one pair rotates
    /// like a complex number; the dims past the rotary slice pass through untouched.
    fn rope(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let t = |data, shape: &[usize]| t(data, shape, device);
        let mut rng = Rng::new(17);
        let (tok, heads, hd, rd) = (3, 2, 8, 4);
        let x = rng.vec(tok * heads * hd, 1.0);
        let ang: Vec<f32> = (0..tok * rd / 2).map(|_| rng.uniform(-3.0, 3.0)).collect();
        let table = |sign: f32| {
            let mut c = vec![0.0; tok * rd];
            let mut s = vec![0.0; tok * rd];
            for ti in 0..tok {
                for j in 0..rd / 2 {
                    let a = ang[ti * rd / 2 + j] * sign;
                    c[ti * rd + j] = a.cos();
                    c[ti * rd + j + rd / 2] = a.cos();
                    s[ti * rd + j] = a.sin();
                    s[ti * rd + j + rd / 2] = a.sin();
                }
            }
            (t(c, &[tok, rd]), t(s, &[tok, rd]))
        };
        let (c, s) = table(1.0);
        let (ci, si) = table(-1.0);
        let xt = t(x.clone(), &[tok, heads, hd]);
        let back = xt.rope(&c, &s, rd).unwrap().rope(&ci, &si, rd).unwrap();
        assert_close("rope inverse", &back.to_vec_f32().unwrap(), &x, budget);
        // Pair (0, rd/2) of token 0 head 0 rotates like a complex number.
        let rot = xt.rope(&c, &s, rd).unwrap().to_vec_f32().unwrap();
        let (a, x0, x1) = (ang[0], x[0], x[rd / 2]);
        assert!((rot[0] - (x0 * a.cos() - x1 * a.sin())).abs() < budget);
        assert!((rot[rd / 2] - (x1 * a.cos() + x0 * a.sin())).abs() < budget);
        // Dims past the rotary slice pass through.
        assert_close("rope pass-through", &rot[rd..hd], &x[rd..hd], 0.0);
    }
}

for_each_backend! {
    /// Shapes that do not fit an op are errors naming them, not panics.
    fn shape_errors(device) {
        let t = |data, shape: &[usize]| t(data, shape, device);
        let a = t(vec![0.0; 6], &[2, 3]);
        let w = t(vec![0.0; 8], &[2, 4]);
        let e = a.linear(&w, None).unwrap_err().to_string();
        assert!(e.contains("[2, 3]") && e.contains("expects 4"), "{e}");
        assert!(a.reshape([4, 2]).is_err());
        assert!(a.narrow(1, 2, 2).is_err());
        let e = t(vec![0.0; 6], &[3, 2])
            .embedding(&[3])
            .unwrap_err()
            .to_string();
        assert!(e.contains("token id 3") && e.contains("3 rows"), "{e}");
    }
}

/// A build without the wgpu backend refuses the device at construction.
#[cfg(not(feature = "wgpu"))]
#[test]
fn wgpu_without_the_feature_is_an_error() {
    assert!(Tensor::zeros([2], &Device::Wgpu(0)).is_err());
    assert!(Tensor::from_f32(vec![1.0], [1], &Device::Wgpu(0)).is_err());
}
