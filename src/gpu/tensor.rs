//! GPU tensors: f32, NCHW, contiguous, like PyTorch.

use std::sync::Arc;

use crate::cpu::HostTensor;
use crate::error::{Error, Result};
use crate::gpu::context::{GpuContext, TensorMemory};
pub use crate::shape::Shape;

/// A GPU buffer holding one f32 tensor. Cloning shares the buffer.
#[derive(Clone)]
pub struct Tensor {
    buffer: Arc<TensorBuffer>,
    shape: Shape,
}

/// A tensor's buffer, counted in its context's [`TensorMemory`] while it lives (recordings
/// keep it alive too).
pub(crate) struct TensorBuffer {
    pub(crate) buffer: wgpu::Buffer,
    bytes: u64,
    memory: Arc<TensorMemory>,
}

impl Drop for TensorBuffer {
    fn drop(&mut self) {
        self.memory.freed(self.bytes);
    }
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tensor{}", self.shape)
    }
}

impl Tensor {
    /// A tensor whose contents are unspecified until a kernel writes it.
    pub fn empty(ctx: &GpuContext, shape: Shape, label: &str) -> Result<Self> {
        if shape.is_empty() {
            return Err(Error::shape(label, format!("empty tensor {shape}")));
        }
        if shape.bytes() > ctx.max_binding_bytes() {
            return Err(Error::shape(
                label,
                format!(
                    "tensor {shape} needs {} MiB, more than the adapter's largest storage binding ({} MiB)",
                    shape.bytes() >> 20,
                    ctx.max_binding_bytes() >> 20
                ),
            ));
        }
        let buffer = ctx.scoped(&format!("allocating {label} {shape}"), || {
            Ok(ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: shape.bytes(),
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }))
        })?;
        ctx.memory.allocated(shape.bytes());
        Ok(Self {
            buffer: Arc::new(TensorBuffer {
                buffer,
                bytes: shape.bytes(),
                memory: ctx.memory.clone(),
            }),
            shape,
        })
    }

    pub fn from_data(ctx: &GpuContext, shape: Shape, data: &[f32], label: &str) -> Result<Self> {
        let t = Self::empty(ctx, shape, label)?;
        t.upload(ctx, data)?;
        Ok(t)
    }

    pub fn from_host(ctx: &GpuContext, host: &HostTensor, label: &str) -> Result<Self> {
        Self::from_data(ctx, host.shape, &host.data, label)
    }

    /// A tensor with every element set to `value` (tests poison outputs with NaN).
    pub fn filled(ctx: &GpuContext, shape: Shape, value: f32, label: &str) -> Result<Self> {
        Self::from_data(ctx, shape, &vec![value; shape.len()], label)
    }

    pub fn shape(&self) -> Shape {
        self.shape
    }

    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer.buffer
    }

    pub(crate) fn buffer_arc(&self) -> &Arc<TensorBuffer> {
        &self.buffer
    }

    /// The same buffer seen with another shape of equal size.
    pub fn reshaped(&self, shape: Shape) -> Result<Self> {
        if shape.len() != self.shape.len() {
            return Err(Error::shape(
                "reshape",
                format!("cannot view {} as {shape}", self.shape),
            ));
        }
        Ok(Self {
            buffer: self.buffer.clone(),
            shape,
        })
    }

    pub fn same_buffer(&self, other: &Tensor) -> bool {
        Arc::ptr_eq(&self.buffer, &other.buffer)
    }

    pub fn upload(&self, ctx: &GpuContext, data: &[f32]) -> Result<()> {
        if data.len() != self.shape.len() {
            return Err(Error::shape(
                "upload",
                format!(
                    "{} values given for a tensor {} of {} elements",
                    data.len(),
                    self.shape,
                    self.shape.len()
                ),
            ));
        }
        ctx.scoped("uploading a tensor", || {
            ctx.queue
                .write_buffer(&self.buffer.buffer, 0, bytemuck::cast_slice(data));
            Ok(())
        })
    }

    pub fn download(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        Ok(download_many(ctx, &[self])?.remove(0))
    }

    pub fn to_host(&self, ctx: &GpuContext) -> Result<HostTensor> {
        Ok(HostTensor::new(self.shape, self.download(ctx)?))
    }
}

/// Reads several tensors back with one copy submission and one map wait.
pub fn download_many(ctx: &GpuContext, tensors: &[&Tensor]) -> Result<Vec<Vec<f32>>> {
    let total: u64 = tensors.iter().map(|t| t.shape.bytes()).sum();
    ctx.scoped("downloading tensors", || {
        let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: total.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        let mut offset = 0;
        for t in tensors {
            encoder.copy_buffer_to_buffer(t.buffer(), 0, &staging, offset, t.shape.bytes());
            offset += t.shape.bytes();
        }
        ctx.queue.submit([encoder.finish()]);
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        ctx.wait()?;
        rx.recv()
            .map_err(|_| Error::Gpu {
                context: "reading back".into(),
                message: "map callback never ran".into(),
            })?
            .map_err(|e| Error::Gpu {
                context: "mapping the readback buffer".into(),
                message: e.to_string(),
            })?;
        let bytes = slice.get_mapped_range().map_err(|e| Error::Gpu {
            context: "reading the readback buffer".into(),
            message: e.to_string(),
        })?;
        let all: &[f32] = bytemuck::cast_slice(&bytes);
        let mut out = Vec::with_capacity(tensors.len());
        let mut at = 0;
        for t in tensors {
            out.push(all[at..at + t.shape.len()].to_vec());
            at += t.shape.len();
        }
        drop(bytes);
        staging.unmap();
        Ok(out)
    })
}
