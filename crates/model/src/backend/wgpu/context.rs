//! One [`WgpuContext`] per adapter ordinal (`Device::Wgpu(n)` is the n-th adapter wgpu
//! enumerates): the device and queue, the kernel registry, the buffer pool, the pending command
//! encoder every op records into, and the dispatch counters. Contexts are made on first use and
//! live for the process; a failure to make one is kept too, so every later op reports the same
//! error without probing the drivers again.

use super::pool::BufferPool;
use super::registry::Registry;
use crate::{Error, Result};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};

/// Limits a session may lower below the adapter's (tests simulate small GPUs with them). Set
/// before the device's first use with [`set_options`].
#[derive(Clone, Copy, Debug, Default)]
pub struct WgpuOptions {
    /// The adapter this device opens (default: its own ordinal), so one adapter can back a
    /// second device with lower limits.
    pub adapter: Option<usize>,
    /// Largest storage-buffer binding, in bytes (the adapter's if `None` or larger).
    pub max_storage_buffer_binding_size: Option<u64>,
    /// Largest buffer, in bytes (the adapter's if `None` or larger).
    pub max_buffer_size: Option<u64>,
}

/// Counters of the work recorded on one device since it was made (or last reset).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DispatchStats {
    /// Compute dispatches recorded.
    pub dispatches: u64,
    /// Buffer-to-buffer copies and clears recorded.
    pub copies: u64,
    /// Command buffers submitted to the queue.
    pub submissions: u64,
    /// Host → device uploads.
    pub uploads: u64,
    /// Device → host reads (each one waits for the queue).
    pub readbacks: u64,
    /// Compute pipelines compiled (the registry's cache misses).
    pub pipelines_compiled: u64,
}

#[derive(Default)]
pub(crate) struct Counters {
    pub dispatches: AtomicU64,
    pub copies: AtomicU64,
    pub submissions: AtomicU64,
    pub uploads: AtomicU64,
    pub readbacks: AtomicU64,
    pub pipelines_compiled: AtomicU64,
}

impl Counters {
    pub(crate) fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
    fn snapshot(&self) -> DispatchStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        DispatchStats {
            dispatches: get(&self.dispatches),
            copies: get(&self.copies),
            submissions: get(&self.submissions),
            uploads: get(&self.uploads),
            readbacks: get(&self.readbacks),
            pipelines_compiled: get(&self.pipelines_compiled),
        }
    }
}

/// Recorded work not yet submitted: ops append to one encoder and the queue sees it at the next
/// read (or after [`MAX_PENDING`] dispatches), so a whole flow step is one submission.
pub(crate) struct Pending {
    pub encoder: Option<wgpu::CommandEncoder>,
    pub recorded: u32,
}

/// Work recorded before a submission is forced (keeps the per-dispatch parameter buffers of
/// one submission bounded).
const MAX_PENDING: u32 = 4096;

/// A wgpu adapter opened for compute.
pub(crate) struct WgpuContext {
    pub ordinal: usize,
    pub info: wgpu::AdapterInfo,
    /// The limits the device was created with (the adapter's, or lower ones from the options).
    pub limits: wgpu::Limits,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub registry: Registry,
    pub pool: BufferPool,
    pub counters: Counters,
    pending: Mutex<Pending>,
    /// The first device error wgpu reported outside an op's own checks (validation, out of memory).
    device_error: Arc<Mutex<Option<String>>>,
    /// A 16-byte buffer bound where a kernel's optional input is absent.
    pub dummy: wgpu::Buffer,
}

/// Locks a mutex even if a panicking thread poisoned it (the data are counters and caches).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

type ContextSlot = std::result::Result<Arc<WgpuContext>, String>;

fn contexts() -> &'static Mutex<HashMap<usize, ContextSlot>> {
    static CONTEXTS: OnceLock<Mutex<HashMap<usize, ContextSlot>>> = OnceLock::new();
    CONTEXTS.get_or_init(Default::default)
}

fn options() -> &'static Mutex<HashMap<usize, WgpuOptions>> {
    static OPTIONS: OnceLock<Mutex<HashMap<usize, WgpuOptions>>> = OnceLock::new();
    OPTIONS.get_or_init(Default::default)
}

/// Sets the options of `Device::Wgpu(ordinal)`; an error once that device is in use.
pub fn set_options(ordinal: usize, opts: WgpuOptions) -> Result<()> {
    if lock(contexts()).contains_key(&ordinal) {
        return Err(Error::Msg(format!(
            "wgpu:{ordinal} is already open; set its options before its first tensor"
        )));
    }
    lock(options()).insert(ordinal, opts);
    Ok(())
}

/// How to get a software adapter where there is no GPU (the CI recipe).
pub(crate) const NO_ADAPTER_HINT: &str = "install Mesa's software Vulkan driver (lavapipe) with \
`apt-get install -y mesa-vulkan-drivers libvulkan1`, or run with --device cpu";

pub(crate) fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all()),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    })
}

/// Every adapter wgpu finds, in ordinal order.
pub(crate) fn adapters(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

impl WgpuContext {
    /// The context of `Device::Wgpu(ordinal)`, opening it on first use.
    pub(crate) fn get(ordinal: usize) -> Result<Arc<WgpuContext>> {
        let mut all = lock(contexts());
        let slot = all
            .entry(ordinal)
            .or_insert_with(|| WgpuContext::open(ordinal).map(Arc::new));
        slot.clone().map_err(|msg| Error::Wgpu {
            adapter: format!("wgpu:{ordinal}"),
            msg,
        })
    }

    fn open(ordinal: usize) -> std::result::Result<WgpuContext, String> {
        let opts = lock(options()).get(&ordinal).copied().unwrap_or_default();
        let instance = instance();
        let mut found = adapters(&instance);
        if found.is_empty() {
            return Err(format!("no GPU adapter found; {NO_ADAPTER_HINT}"));
        }
        let count = found.len();
        let index = opts.adapter.unwrap_or(ordinal);
        if index >= count {
            let names: Vec<String> = found.iter().map(|a| a.get_info().name).collect();
            return Err(format!(
                "there is no adapter {index}: {count} found ({}); use wgpu:0..{} or --device cpu",
                names.join(", "),
                count - 1
            ));
        }
        let adapter = found.swap_remove(index);
        let info = adapter.get_info();
        let mut limits = adapter.limits();
        if let Some(b) = opts.max_storage_buffer_binding_size {
            limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(b);
        }
        if let Some(b) = opts.max_buffer_size {
            limits.max_buffer_size = limits.max_buffer_size.min(b);
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("internvla"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| format!("{} refused a device: {e}", info.name))?;
        // wgpu's default handler panics; keep the first error and report it from the next op.
        let device_error: Arc<Mutex<Option<String>>> = Arc::default();
        let sink = device_error.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            lock(&sink).get_or_insert_with(|| e.to_string());
        }));
        let dummy = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("absent input"),
            size: 16,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        Ok(WgpuContext {
            ordinal,
            info,
            limits,
            device,
            queue,
            registry: Registry::default(),
            pool: BufferPool::default(),
            counters: Counters::default(),
            pending: Mutex::new(Pending {
                encoder: None,
                recorded: 0,
            }),
            device_error,
            dummy,
        })
    }

    /// The adapter's name, for errors.
    pub(crate) fn adapter_name(&self) -> String {
        format!("wgpu:{} {}", self.ordinal, self.info.name)
    }

    /// An error about this adapter.
    pub(crate) fn error(&self, msg: impl Into<String>) -> Error {
        Error::Wgpu {
            adapter: self.adapter_name(),
            msg: msg.into(),
        }
    }

    /// Records into the pending encoder (made if there is none).
    pub(crate) fn record<R>(&self, f: impl FnOnce(&mut wgpu::CommandEncoder) -> R) -> Result<R> {
        let mut pending = lock(&self.pending);
        let encoder = pending.encoder.get_or_insert_with(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
        });
        let r = f(encoder);
        pending.recorded += 1;
        if pending.recorded >= MAX_PENDING {
            self.submit_locked(&mut pending);
        }
        drop(pending);
        self.check()?;
        Ok(r)
    }

    fn submit_locked(&self, pending: &mut Pending) {
        if let Some(encoder) = pending.encoder.take() {
            self.queue.submit([encoder.finish()]);
            Counters::bump(&self.counters.submissions);
        }
        pending.recorded = 0;
    }

    /// Submits the recorded work.
    pub(crate) fn flush(&self) -> Result<()> {
        self.submit_locked(&mut lock(&self.pending));
        self.check()
    }

    /// Waits until the queue is idle.
    pub(crate) fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| self.error(format!("waiting for the queue: {e}")))?;
        self.check()
    }

    /// The device error wgpu reported since the last check, as this op's error.
    pub(crate) fn check(&self) -> Result<()> {
        match lock(&self.device_error).take() {
            Some(e) => Err(self.error(e)),
            None => Ok(()),
        }
    }

    pub(crate) fn stats(&self) -> DispatchStats {
        self.counters.snapshot()
    }
}

/// The counters of `Device::Wgpu(ordinal)` (zeros if it was never opened).
pub fn dispatch_stats(ordinal: usize) -> DispatchStats {
    match lock(contexts()).get(&ordinal) {
        Some(Ok(ctx)) => ctx.stats(),
        _ => DispatchStats::default(),
    }
}

/// Submits the pending work of `Device::Wgpu(ordinal)` and waits for it (benchmarks time with it).
pub fn synchronize(ordinal: usize) -> Result<()> {
    let ctx = WgpuContext::get(ordinal)?;
    ctx.flush()?;
    ctx.wait()
}
