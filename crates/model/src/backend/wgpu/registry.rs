//! The kernel registry: every WGSL source (`kernels/*.wgsl`, compiled into the binary), how a
//! kernel and its specialisation compose into one shader, a pipeline cache keyed by both, and
//! the one place a dispatch is recorded (parameters, bindings, workgroups, counters).
//!
//! Each shader is validated by naga (wgpu's own front end) before wgpu sees it, so a shader that
//! does not compile is an error naming the kernel and the line, not a device panic.

use super::context::{lock, Counters, WgpuContext};
use super::pool::GpuBuffer;
use crate::Result;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use wgpu::util::DeviceExt;

/// The kernels, one per WGSL file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Kernel {
    Unary,
    Binary,
    Norm,
    Rope,
    Attention,
    CausalConv,
    DeltaRule,
    Gemm,
    Cast,
    Gather,
    Scatter,
    StridedCopy,
    Permute,
}

/// How a GEMM's right operand is stored (its `load_b` snippet).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum WeightFormat {
    F32,
    Bf16,
    /// IEEE half: weights kept in f16 by an f16 storage mode (widened from its bit fields in the shader).
    #[allow(dead_code)]
    F16,
}

/// Compile-time choices of a kernel; part of the pipeline key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Spec {
    None,
    /// B's storage, and whether A is read as vec4 (K a multiple of 4).
    Gemm(WeightFormat, bool),
    /// Workgroup copy of q sized for head dims up to `head_dim_max`; `v_per_thread` = ⌈dv/64⌉.
    Attention {
        head_dim_max: u32,
        v_per_thread: u32,
    },
    /// The state column length.
    DeltaRule {
        k_dim: u32,
    },
}

impl Kernel {
    #[cfg(test)]
    pub(crate) const ALL: [Kernel; 13] = [
        Kernel::Unary,
        Kernel::Binary,
        Kernel::Norm,
        Kernel::Rope,
        Kernel::Attention,
        Kernel::CausalConv,
        Kernel::DeltaRule,
        Kernel::Gemm,
        Kernel::Cast,
        Kernel::Gather,
        Kernel::Scatter,
        Kernel::StridedCopy,
        Kernel::Permute,
    ];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Kernel::Unary => "unary",
            Kernel::Binary => "binary",
            Kernel::Norm => "norm",
            Kernel::Rope => "rope",
            Kernel::Attention => "attention",
            Kernel::CausalConv => "conv",
            Kernel::DeltaRule => "delta_rule",
            Kernel::Gemm => "gemm",
            Kernel::Cast => "cast",
            Kernel::Gather => "gather",
            Kernel::Scatter => "scatter",
            Kernel::StridedCopy => "strided_copy",
            Kernel::Permute => "permute",
        }
    }

    fn file(self) -> &'static str {
        match self {
            Kernel::Unary => include_str!("kernels/unary.wgsl"),
            Kernel::Binary => include_str!("kernels/binary.wgsl"),
            Kernel::Norm => include_str!("kernels/norm.wgsl"),
            Kernel::Rope => include_str!("kernels/rope.wgsl"),
            Kernel::Attention => include_str!("kernels/attention.wgsl"),
            Kernel::CausalConv => include_str!("kernels/conv.wgsl"),
            Kernel::DeltaRule => include_str!("kernels/delta_rule.wgsl"),
            Kernel::Gemm => include_str!("kernels/gemm.wgsl"),
            Kernel::Cast => include_str!("kernels/cast.wgsl"),
            Kernel::Gather => include_str!("kernels/gather.wgsl"),
            Kernel::Scatter => include_str!("kernels/scatter.wgsl"),
            Kernel::StridedCopy => include_str!("kernels/strided_copy.wgsl"),
            Kernel::Permute => include_str!("kernels/permute.wgsl"),
        }
    }

    /// Specialisations the naga test compiles (every snippet and a few sizes of each constant).
    #[cfg(test)]
    pub(crate) fn test_specs(self) -> Vec<Spec> {
        match self {
            Kernel::Gemm => [WeightFormat::F32, WeightFormat::Bf16, WeightFormat::F16]
                .into_iter()
                .flat_map(|f| [Spec::Gemm(f, false), Spec::Gemm(f, true)])
                .collect(),
            Kernel::Attention => vec![
                Spec::Attention {
                    head_dim_max: 64,
                    v_per_thread: 1,
                },
                Spec::Attention {
                    head_dim_max: 256,
                    v_per_thread: 4,
                },
            ],
            Kernel::DeltaRule => vec![Spec::DeltaRule { k_dim: 8 }, Spec::DeltaRule { k_dim: 128 }],
            _ => vec![Spec::None],
        }
    }
}

/// The WGSL of `kernel` under `spec`: constants and snippets first, then the kernel file.
pub(crate) fn source(kernel: Kernel, spec: Spec) -> String {
    let header = match spec {
        Spec::None => String::new(),
        Spec::Gemm(..) => String::new(),
        Spec::Attention {
            head_dim_max,
            v_per_thread,
        } => format!(
            "const HEAD_DIM_MAX: u32 = {head_dim_max}u;\nconst V_PER_THREAD: u32 = {v_per_thread}u;\n"
        ),
        Spec::DeltaRule { k_dim } => format!("const K_DIM: u32 = {k_dim}u;\n"),
    };
    let mut src = header + kernel.file();
    if let Spec::Gemm(format, a_vec4) = spec {
        src.push_str(if a_vec4 {
            include_str!("kernels/gemm_a_vec4.wgsl")
        } else {
            include_str!("kernels/gemm_a_scalar.wgsl")
        });
        src.push_str(match format {
            WeightFormat::F32 => include_str!("kernels/load_f32.wgsl"),
            WeightFormat::Bf16 => include_str!("kernels/load_bf16.wgsl"),
            WeightFormat::F16 => include_str!("kernels/load_f16.wgsl"),
        });
    }
    src
}

/// Parses and validates WGSL with naga; the error names the kernel and shows the line.
pub(crate) fn validate(name: &str, src: &str) -> std::result::Result<(), String> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| format!("kernel {name} does not parse: {}", e.emit_to_string(src)))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::default(),
    )
    .validate(&module)
    .map_err(|e| format!("kernel {name} does not validate: {}", e.emit_to_string(src)))?;
    Ok(())
}

/// Compiled pipelines by kernel and specialisation.
#[derive(Default)]
pub(crate) struct Registry {
    pipelines: Mutex<HashMap<(Kernel, Spec), Arc<wgpu::ComputePipeline>>>,
}

/// One binding of a dispatch (in binding order after the parameters at binding 0).
pub(crate) enum Bind<'a> {
    /// The data bytes of a buffer.
    Whole(&'a GpuBuffer),
    /// `size` bytes from byte `offset` (a window of a buffer larger than one binding).
    Window(&'a GpuBuffer, u64, u64),
    /// The context's dummy buffer, for an absent optional input.
    Absent,
}

/// A size or index as a kernel parameter (kernels index with 32-bit words).
pub(crate) fn word(x: usize) -> Result<u32> {
    u32::try_from(x).map_err(|_| {
        crate::Error::Msg(format!(
            "wgpu: {x} is beyond the 32-bit indexing of the kernels; use --device cpu"
        ))
    })
}

/// Workgroups for `threads` invocations of a 256-wide 1-D kernel, folded into y past the
/// per-dimension limit (kernels index `gid.x + gid.y · nwg.x · 256`).
pub(crate) fn grid(ctx: &WgpuContext, threads: u64) -> Result<[u32; 3]> {
    let groups = threads.div_ceil(256).max(1);
    let max = u64::from(ctx.limits.max_compute_workgroups_per_dimension);
    let x = groups.min(max);
    let y = groups.div_ceil(x);
    if y > max {
        return Err(ctx.error(format!(
            "{threads} invocations exceed this adapter's {max}×{max} workgroups per dispatch"
        )));
    }
    Ok([x as u32, y as u32, 1])
}

impl WgpuContext {
    /// Compiles (once) `source` as the pipeline of `key`: naga first, then wgpu inside an error
    /// scope, so both kinds of failure come back as errors naming the kernel and the adapter.
    fn compile(&self, name: &str, src: &str) -> Result<wgpu::ComputePipeline> {
        validate(name, src).map_err(|e| self.error(e))?;
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(self.error(format!("kernel {name} failed to compile: {e}")));
        }
        Counters::bump(&self.counters.pipelines_compiled);
        Ok(pipeline)
    }

    /// Compiles WGSL outside the registry (the bad-shader test's hook).
    #[cfg(test)]
    pub(crate) fn compile_for_test(&self, name: &str, src: &str) -> Result<()> {
        self.compile(name, src).map(drop)
    }

    fn pipeline(&self, kernel: Kernel, spec: Spec) -> Result<Arc<wgpu::ComputePipeline>> {
        if let Some(p) = lock(&self.registry.pipelines).get(&(kernel, spec)) {
            return Ok(p.clone());
        }
        let name = format!("{}{}", kernel.name(), spec_suffix(spec));
        let pipeline = Arc::new(self.compile(&name, &source(kernel, spec))?);
        lock(&self.registry.pipelines).insert((kernel, spec), pipeline.clone());
        Ok(pipeline)
    }

    /// Records one dispatch of `kernel` with `params` at binding 0 and `binds` at 1.. .
    pub(crate) fn dispatch(
        &self,
        kernel: Kernel,
        spec: Spec,
        params: &[u32],
        binds: &[Bind<'_>],
        groups: [u32; 3],
    ) -> Result<()> {
        let pipeline = self.pipeline(kernel, spec)?;
        let params = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::cast_slice(params),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let max = self.limits.max_storage_buffer_binding_size;
        let mut resources = Vec::with_capacity(binds.len() + 1);
        resources.push(params.as_entire_buffer_binding());
        for (i, b) in binds.iter().enumerate() {
            let (buffer, offset, size) = match *b {
                Bind::Whole(buf) => (buf.raw(), 0, buf.len_bytes.div_ceil(4).max(1) * 4),
                Bind::Window(buf, offset, size) => (buf.raw(), offset, size.div_ceil(4).max(1) * 4),
                Bind::Absent => (&self.dummy, 0, 16),
            };
            if size > max {
                return Err(self.error(format!(
                    "kernel {} input {} holds {size} bytes, above this adapter's \
                     max_storage_buffer_binding_size of {max} bytes",
                    kernel.name(),
                    i + 1
                )));
            }
            resources.push(wgpu::BufferBinding {
                buffer,
                offset,
                size: wgpu::BufferSize::new(size),
            });
        }
        let entries: Vec<wgpu::BindGroupEntry<'_>> = resources
            .into_iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: wgpu::BindingResource::Buffer(r),
            })
            .collect();
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.name()),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        self.record(|enc| {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(kernel.name()),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
        })?;
        Counters::bump(&self.counters.dispatches);
        Ok(())
    }

    /// Records a copy of `bytes` bytes between buffers (offsets and size in whole words).
    pub(crate) fn copy(
        &self,
        src: &GpuBuffer,
        src_offset: u64,
        dst: &GpuBuffer,
        dst_offset: u64,
        bytes: u64,
    ) -> Result<()> {
        if bytes == 0 {
            return Ok(());
        }
        self.record(|enc| {
            enc.copy_buffer_to_buffer(src.raw(), src_offset, dst.raw(), dst_offset, bytes)
        })?;
        Counters::bump(&self.counters.copies);
        Ok(())
    }

    /// Records zeroing the first `bytes` of `dst`.
    pub(crate) fn clear(&self, dst: &GpuBuffer, bytes: u64) -> Result<()> {
        let bytes = bytes.div_ceil(4) * 4;
        if bytes == 0 {
            return Ok(());
        }
        self.record(|enc| enc.clear_buffer(dst.raw(), 0, Some(bytes)))?;
        Counters::bump(&self.counters.copies);
        Ok(())
    }
}

fn spec_suffix(spec: Spec) -> String {
    match spec {
        Spec::None => String::new(),
        Spec::Gemm(f, a_vec4) => format!("[{f:?}{}]", if a_vec4 { ", vec4 A" } else { "" }),
        Spec::Attention {
            head_dim_max,
            v_per_thread,
        } => format!("[d≤{head_dim_max}, {v_per_thread} v/thread]"),
        Spec::DeltaRule { k_dim } => format!("[dk {k_dim}]"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel under every specialisation it is compiled with parses and validates (no
    /// adapter needed: naga is the compiler wgpu runs).
    #[test]
    fn every_shader_validates_with_naga() {
        for kernel in Kernel::ALL {
            for spec in kernel.test_specs() {
                let src = source(kernel, spec);
                if let Err(e) = validate(kernel.name(), &src) {
                    panic!("{e}");
                }
            }
        }
    }

    /// A shader with an error is refused with the kernel's name and the offending line.
    #[test]
    fn a_broken_shader_is_an_error_naming_it() {
        let src = source(Kernel::Binary, Spec::None).replace("a[i] * bv", "a[i] * undefined_name");
        let e = validate("binary", &src).unwrap_err();
        assert!(
            e.contains("kernel binary") && e.contains("undefined_name"),
            "{e}"
        );
    }

    /// Through a real device: the error names the kernel and the adapter and hints at the CPU
    /// backend (needs an adapter; CI has lavapipe).
    #[test]
    fn a_shader_that_does_not_compile_is_an_error_naming_kernel_and_adapter() {
        let ctx = WgpuContext::get(0).unwrap_or_else(|e| {
            panic!("this test needs a wgpu adapter ({e}); apt-get install -y mesa-vulkan-drivers libvulkan1")
        });
        let src = source(Kernel::Binary, Spec::None).replace("a[i] * bv", "a[i] * undefined_name");
        let e = ctx
            .compile_for_test("binary", &src)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("kernel binary") && e.contains("wgpu:0") && e.contains("--device cpu"),
            "{e}"
        );
    }
}
