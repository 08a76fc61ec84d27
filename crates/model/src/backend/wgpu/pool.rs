//! Device buffers and their pool. Creating a WebGPU buffer is expensive (an allocation and, on
//! most drivers, zeroing), and a flow step makes the same activation shapes every time, so op
//! outputs come from size classes of freed buffers and go back when their tensor is dropped.
//! Uploads (weights, inputs) get buffers of their exact size, made mapped with the data in them.
//!
//! Reusing a buffer while earlier recorded work still reads it is safe: every use is recorded
//! into the same queue, in order, and wgpu orders the passes.

use super::context::{lock, Counters, WgpuContext};
use crate::Result;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use wgpu::util::DeviceExt;

/// Bytes of freed buffers the pool keeps at most; beyond it freed buffers are released.
const POOL_CAP_BYTES: u64 = 2 << 30;

pub(crate) const USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

#[derive(Default)]
pub(crate) struct BufferPool {
    free: Mutex<PoolState>,
}

#[derive(Default)]
struct PoolState {
    by_size: HashMap<u64, Vec<wgpu::Buffer>>,
    bytes: u64,
}

/// The size class of a request: powers of two up to 1 MiB, then whole MiB (at most 1/8 waste
/// past 8 MiB, and a step's shapes land in the same classes every time).
fn size_class(bytes: u64) -> u64 {
    let bytes = bytes.max(16);
    if bytes <= 1 << 20 {
        bytes.next_power_of_two()
    } else {
        bytes.div_ceil(1 << 20) << 20
    }
}

/// One device buffer of a tensor; pooled buffers return to the pool when dropped.
pub(crate) struct GpuBuffer {
    buffer: Option<wgpu::Buffer>,
    /// Bytes of data (the buffer may be larger: its size class).
    pub len_bytes: u64,
    pooled: bool,
    ctx: Arc<WgpuContext>,
}

impl std::fmt::Debug for GpuBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuBuffer({} bytes)", self.len_bytes)
    }
}

impl GpuBuffer {
    pub(crate) fn raw(&self) -> &wgpu::Buffer {
        // Only `drop` takes it.
        self.buffer.as_ref().unwrap_or(&self.ctx.dummy)
    }
    pub(crate) fn ctx(&self) -> &Arc<WgpuContext> {
        &self.ctx
    }
}

impl Drop for GpuBuffer {
    fn drop(&mut self) {
        let Some(buffer) = self.buffer.take() else {
            return;
        };
        if !self.pooled {
            return;
        }
        let mut free = lock(&self.ctx.pool.free);
        let size = buffer.size();
        if free.bytes + size <= POOL_CAP_BYTES {
            free.bytes += size;
            free.by_size.entry(size).or_default().push(buffer);
        }
    }
}

impl WgpuContext {
    /// Refuses a buffer larger than the device allows, naming the limit.
    fn check_buffer_size(&self, what: &str, bytes: u64) -> Result<()> {
        if bytes > self.limits.max_buffer_size {
            return Err(self.error(format!(
                "{what} needs a buffer of {bytes} bytes, above this adapter's max_buffer_size of {} bytes",
                self.limits.max_buffer_size
            )));
        }
        Ok(())
    }

    /// A buffer for an op's output of `len_bytes`, from the pool when one of its class is free.
    pub(crate) fn output(self: &Arc<Self>, what: &str, len_bytes: u64) -> Result<GpuBuffer> {
        let class = size_class(len_bytes.div_ceil(4) * 4);
        self.check_buffer_size(what, len_bytes.max(16).div_ceil(4) * 4)?;
        let reused = {
            let mut free = lock(&self.pool.free);
            let hit = free.by_size.get_mut(&class).and_then(Vec::pop);
            if hit.is_some() {
                free.bytes -= class;
            }
            hit
        };
        let buffer = match reused {
            Some(b) => b,
            None => {
                // Past the class the device allows, an exact size still may fit.
                let size = if class <= self.limits.max_buffer_size {
                    class
                } else {
                    len_bytes.max(16).div_ceil(4) * 4
                };
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: None,
                    size,
                    usage: USAGE,
                    mapped_at_creation: false,
                })
            }
        };
        Ok(GpuBuffer {
            buffer: Some(buffer),
            len_bytes,
            pooled: true,
            ctx: self.clone(),
        })
    }

    /// A buffer holding `bytes` (padded to a word), made with the data in it.
    pub(crate) fn upload(self: &Arc<Self>, what: &str, bytes: &[u8]) -> Result<GpuBuffer> {
        let len_bytes = bytes.len() as u64;
        let padded = len_bytes.max(16).div_ceil(4) * 4;
        self.check_buffer_size(what, padded)?;
        let buffer = if padded == len_bytes {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: None,
                    contents: bytes,
                    usage: USAGE,
                })
        } else {
            let mut data = bytes.to_vec();
            data.resize(padded as usize, 0);
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: None,
                    contents: &data,
                    usage: USAGE,
                })
        };
        Counters::bump(&self.counters.uploads);
        self.check()?;
        Ok(GpuBuffer {
            buffer: Some(buffer),
            len_bytes,
            pooled: false,
            ctx: self.clone(),
        })
    }

    /// The first `len_bytes` of `buffer`, read back to the host (submits and waits).
    pub(crate) fn read(&self, buffer: &GpuBuffer, len_bytes: u64) -> Result<Vec<u8>> {
        let size = len_bytes.div_ceil(4) * 4;
        if size == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.record(|enc| enc.copy_buffer_to_buffer(buffer.raw(), 0, &staging, 0, size))?;
        Counters::bump(&self.counters.copies);
        self.flush()?;
        let (tx, rx) = std::sync::mpsc::channel();
        staging
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |r| drop(tx.send(r)));
        self.wait()?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(self.error(format!("mapping a result for reading: {e}"))),
            Err(_) => return Err(self.error("the read of a result never completed")),
        }
        let view = staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| self.error(format!("reading a mapped result: {e}")))?;
        let mut out = view.to_vec();
        drop(view);
        staging.unmap();
        out.truncate(len_bytes as usize);
        Counters::bump(&self.counters.readbacks);
        Ok(out)
    }
}
