//! What `internvla doctor` shows about the GPUs: every adapter wgpu enumerates, with the features
//! and limits the kernels care about. Enumerating opens no device.

use super::context::{adapters, instance, NO_ADAPTER_HINT};

/// One adapter as wgpu reports it (`Device::Wgpu(ordinal)` opens it).
#[derive(Clone, Debug)]
pub struct AdapterReport {
    /// Its `wgpu:N` ordinal.
    pub ordinal: usize,
    /// Adapter name (`llvmpipe (LLVM 15.0.6, 256 bits)` for lavapipe).
    pub name: String,
    /// Graphics API (Vulkan, Metal, Dx12, Gl).
    pub backend: String,
    /// Discrete, integrated, virtual or CPU.
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
    /// `SHADER_F16`: f16 arithmetic in shaders.
    pub shader_f16: bool,
    /// Subgroup operations, and the subgroup sizes.
    pub subgroups: Option<(u32, u32)>,
    /// Largest storage-buffer binding (bytes): bigger weights are bound in windows.
    pub max_storage_buffer_binding_size: u64,
    /// Largest buffer (bytes): no tensor may be bigger.
    pub max_buffer_size: u64,
    /// Workgroup memory (bytes).
    pub max_compute_workgroup_storage_size: u32,
    /// Invocations per workgroup.
    pub max_compute_invocations_per_workgroup: u32,
    /// Workgroups per dispatch dimension.
    pub max_compute_workgroups_per_dimension: u32,
}

/// Every adapter wgpu finds, in ordinal order (empty without one).
pub fn adapters_report() -> Vec<AdapterReport> {
    adapters(&instance())
        .into_iter()
        .enumerate()
        .map(|(ordinal, a)| {
            let info = a.get_info();
            let features = a.features();
            let limits = a.limits();
            AdapterReport {
                ordinal,
                name: info.name,
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                driver: format!("{} {}", info.driver, info.driver_info)
                    .trim()
                    .to_string(),
                shader_f16: features.contains(wgpu::Features::SHADER_F16),
                subgroups: features
                    .contains(wgpu::Features::SUBGROUP)
                    .then_some((info.subgroup_min_size, info.subgroup_max_size)),
                max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
                max_buffer_size: limits.max_buffer_size,
                max_compute_workgroup_storage_size: limits.max_compute_workgroup_storage_size,
                max_compute_invocations_per_workgroup: limits.max_compute_invocations_per_workgroup,
                max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
            }
        })
        .collect()
}

/// How to get an adapter where there is none.
pub fn no_adapter_hint() -> &'static str {
    NO_ADAPTER_HINT
}
