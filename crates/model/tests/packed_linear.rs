//! Linear weights in the form their backend computes `linear` with (on the CPU, the packed
//! panels of its GEMM kernel), seen from the tensor API: `linear` agrees with the f64 reference
//! and with the row-major weight, reading the weight back is lossless, row gathers work, and
//! `Linear::load` goes through the backend's linear-weight hook. On the CPU, every other op on a
//! packed weight is a typed error.

mod common;

use common::{assert_close, for_each_backend, Rng};
use internvla_model::backend::reference;
use internvla_model::nn::Linear;
use internvla_model::weights::{synthetic, WeightDTypePolicy};
use internvla_model::{DType, Device, Error, Tensor};

/// An f32 tensor on `device`.
fn t(data: Vec<f32>, shape: &[usize], device: &Device) -> Tensor {
    common::tensor(data, shape, device)
}

/// The weight as its backend computes `linear` with it: on the CPU the packed panels, forced so
/// that every shape here runs the packed kernel; elsewhere the backend's linear-weight hook.
fn prepared(w: &Tensor) -> Tensor {
    if w.device().is_cpu() {
        w.pack_for_cpu_linear().unwrap()
    } else {
        w.prepare_linear_weight().unwrap()
    }
}

for_each_backend! {
    /// `linear` (with bias) and a batch-shared `matmul_t` through a prepared weight.
    fn prepared_linear(device, budget) budget { cpu: 1e-4, wgpu: 1e-4 } {
        let mut rng = Rng::new(21);
        for &(lead, m, k, n) in &[
            (1, 1, 64, 96),
            (1, 17, 257, 145),
            (2, 50, 300, 100),
            (1, 100, 1024, 48),
        ] {
            let x = rng.vec(lead * m * k, 1.0);
            let w = rng.vec(n * k, 1.0 / (k as f32).sqrt());
            let b = rng.vec(n, 0.1);
            let xt = t(x.clone(), &[lead, m, k], device);
            let (wt, bt) = (t(w.clone(), &[n, k], device), t(b.clone(), &[n], device));
            let packed = prepared(&wt);
            if device.is_cpu() {
                assert!(packed.is_packed_for_linear() && !wt.is_packed_for_linear());
            }
            assert_eq!((packed.dims(), packed.dtype()), (wt.dims(), DType::F32));
            let got = xt.linear(&packed, Some(&bt)).unwrap();
            assert_eq!(got.dims(), [lead, m, n]);
            let got = got.to_vec_f32().unwrap();
            let mut want = reference::matmul(&x, &w, lead * m, k, n, true);
            want.iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v += b[i % n]);
            assert_close(
                &format!("prepared linear {lead}x{m}x{k}x{n}"),
                &got,
                &want,
                budget,
            );
            let plain = xt.linear(&wt, Some(&bt)).unwrap().to_vec_f32().unwrap();
            assert_close(
                &format!("prepared vs plain {lead}x{m}x{k}x{n}"),
                &got,
                &plain,
                budget,
            );
            // matmul_t with the prepared weight shared by a batch is the same product.
            let mt = xt.matmul_t(&packed).unwrap().to_vec_f32().unwrap();
            assert_close(
                "prepared matmul_t",
                &mt,
                &reference::matmul(&x, &w, lead * m, k, n, true),
                budget,
            );
        }
    }
}

for_each_backend! {
    /// A prepared bf16 weight stays bf16, computes with its widened values and unpacks to its
    /// original bits.
    fn prepared_bf16_linear(device, budget) budget { cpu: 1e-4, wgpu: 1e-4 } {
        let mut rng = Rng::new(22);
        let (m, k, n) = (33, 200, 130);
        let x = rng.vec(m * k, 1.0);
        let w16: Vec<half::bf16> = rng
            .vec(n * k, 0.1)
            .into_iter()
            .map(half::bf16::from_f32)
            .collect();
        let wf: Vec<f32> = w16.iter().map(|v| v.to_f32()).collect();
        let packed = prepared(&Tensor::from_bf16(w16.clone(), vec![n, k], device).unwrap());
        assert_eq!(packed.dtype(), DType::BF16);
        let y = t(x.clone(), &[m, k], device)
            .linear(&packed, None)
            .unwrap()
            .to_vec_f32()
            .unwrap();
        assert_close(
            "prepared bf16 linear",
            &y,
            &reference::matmul(&x, &wf, m, k, n, true),
            budget,
        );
        // Unpacking to bf16 gives the original bits back.
        let back = packed.to_dtype(DType::BF16).unwrap();
        assert!(!back.is_packed_for_linear());
        assert_eq!(back.to_vec_f32().unwrap(), wf);
    }
}

for_each_backend! {
    /// Reading a prepared weight back (to the host, by dtype conversion, by row gathers) gives
    /// the row-major values exactly; preparing it again changes nothing.
    fn prepared_weight_reads_back_losslessly(device) {
        let mut rng = Rng::new(23);
        let (n, k) = (101, 70);
        let w = rng.vec(n * k, 1.0);
        let packed = prepared(&t(w.clone(), &[n, k], device));
        assert_eq!(packed.to_vec_f32().unwrap(), w);
        let unpacked = packed.to_dtype(DType::F32).unwrap();
        assert!(!unpacked.is_packed_for_linear());
        assert_eq!(unpacked.to_vec_f32().unwrap(), w);
        let rows = packed
            .embedding(&[0, 100, 47, 48])
            .unwrap()
            .to_vec_f32()
            .unwrap();
        let want: Vec<f32> = [0usize, 100, 47, 48]
            .iter()
            .flat_map(|&r| w[r * k..(r + 1) * k].to_vec())
            .collect();
        assert_eq!(rows, want);
        assert_eq!(prepared(&packed).to_vec_f32().unwrap(), w);
        assert_eq!(
            packed
                .prepare_linear_weight()
                .unwrap()
                .to_vec_f32()
                .unwrap(),
            w
        );
    }
}

/// The CPU's packed layout is only for `linear`: other ops say so with a typed error.
#[test]
fn other_ops_on_a_packed_weight_are_typed_errors() {
    let cpu = &Device::Cpu;
    let w = t(vec![0.5; 96 * 64], &[96, 64], cpu)
        .pack_for_cpu_linear()
        .unwrap();
    let packed_err = |r: internvla_model::Result<Tensor>, what: &str| match r {
        Err(Error::PackedWeight { .. }) => {}
        other => panic!("{what}: expected a packed-weight error, got {other:?}"),
    };
    let x = t(vec![1.0; 2 * 64], &[2, 64], cpu);
    packed_err(w.add(&w), "add");
    packed_err(w.silu(), "silu");
    packed_err(w.transpose(0, 1), "transpose");
    packed_err(w.narrow(0, 0, 3), "narrow");
    packed_err(w.rms_norm(&t(vec![1.0; 64], &[64], cpu), 1e-6), "rms_norm");
    packed_err(Tensor::cat(&[&w, &w], 0), "cat");
    packed_err(w.linear(&w, None), "packed input of linear");
    packed_err(
        t(vec![1.0; 2 * 96], &[2, 96], cpu).matmul(&w),
        "matmul without transpose",
    );
    // A reshaped packed weight is no longer the [N, K] the kernel was packed for.
    assert!(x.linear(&w.reshape([64, 96]).unwrap(), None).is_err());
    assert!(t(vec![0.0; 4], &[4], cpu).pack_for_cpu_linear().is_err());
    assert!(Tensor::from_i64(vec![1; 4], vec![2, 2], cpu)
        .unwrap()
        .pack_for_cpu_linear()
        .is_err());
}

for_each_backend! {
    /// `Linear::load` goes through the linear-weight hook (on the CPU: wide layers packed,
    /// narrow ones left row-major for faer) and computes what its plain weight computes.
    fn linear_load_prepares_the_weight(device, budget) budget { cpu: 1e-4, wgpu: 1e-4 } {
        for policy in [WeightDTypePolicy::F32, WeightDTypePolicy::KeepBf16Matrices] {
            let wide = synthetic::synthesize(device, 1, policy, |w| {
                Linear::load(&w.pp("up_proj"), 3072, 1024, false)
            })
            .unwrap();
            let narrow = synthetic::synthesize(device, 1, policy, |w| {
                Linear::load(&w.pp("in_proj_b"), 16, 2048, false)
            })
            .unwrap();
            if device.is_cpu() {
                assert!(
                    wide.weight.is_packed_for_linear(),
                    "{policy:?}: a 3072×1024 layer is packed"
                );
                assert!(
                    !narrow.weight.is_packed_for_linear(),
                    "{policy:?}: a 16-wide layer stays row-major for faer"
                );
            }
            // Either way the layer computes the same thing as its row-major weight.
            let x = t(Rng::new(5).vec(7 * 1024, 1.0), &[7, 1024], device);
            let row_major = wide.weight.to_dtype(DType::F32).unwrap();
            let want = x.linear(&row_major, None).unwrap().to_vec_f32().unwrap();
            assert_close(
                &format!("{policy:?} loaded layer"),
                &wide.forward(&x).unwrap().to_vec_f32().unwrap(),
                &want,
                budget,
            );
        }
    }
}
