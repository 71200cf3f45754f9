//! Recording dispatches and submitting them together.
//!
//! Ops do not talk to the queue. They append dispatches to a [`Recorder`]; `finish` packs every
//! dispatch's parameters into one uniform buffer and builds the bind groups once, giving a
//! [`Recording`] that is encoded into compute passes (one per named stage) and submitted as a
//! single command buffer, as often as wanted: a planned forward is recorded once and replayed.

use std::ops::Range;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::context::GpuContext;
use crate::gpu::pipeline::{Access, Pipeline, ShaderSpec};
use crate::gpu::tensor::{Tensor, TensorBuffer};
use crate::gpu::uniform::UniformLayout;

struct PendingDispatch {
    pipeline: Arc<Pipeline>,
    label: Arc<str>,
    uniform: Range<u64>,
    buffers: Vec<Arc<TensorBuffer>>,
    workgroups: [u32; 3],
}

pub struct Recorder<'a> {
    ctx: &'a GpuContext,
    uniforms: Vec<u8>,
    dispatches: Vec<PendingDispatch>,
    /// (stage name, index of its first dispatch)
    stages: Vec<(String, usize)>,
    timestamps: bool,
    /// Attached to later dispatches, for profiles (`Recorder::label`).
    label: Arc<str>,
}

impl<'a> Recorder<'a> {
    pub fn new(ctx: &'a GpuContext) -> Self {
        Self {
            ctx,
            uniforms: Vec::new(),
            dispatches: Vec::new(),
            stages: Vec::new(),
            timestamps: false,
            label: Arc::from(""),
        }
    }

    pub fn ctx(&self) -> &'a GpuContext {
        self.ctx
    }

    /// Asks for GPU timestamps around each stage, where the adapter has them.
    pub fn with_timestamps(mut self) -> Self {
        self.timestamps = self.ctx.has_timestamps();
        self
    }

    /// Starts a named stage: later dispatches belong to it (and get their own pass, timed).
    pub fn stage(&mut self, name: &str) {
        self.stages.push((name.to_string(), self.dispatches.len()));
    }

    pub fn dispatch_count(&self) -> usize {
        self.dispatches.len()
    }

    /// Names the layer later dispatches belong to; only profiles read it.
    pub fn label(&mut self, name: &str) {
        if *self.label != *name {
            self.label = Arc::from(name);
        }
    }

    /// Appends one dispatch of `spec` with `params` at binding 0 and `buffers` at bindings 1...
    /// `params` is checked against the kernel's WGSL struct the first time the pipeline meets
    /// its type ([`crate::gpu::uniform`]).
    pub fn dispatch<P: UniformLayout>(
        &mut self,
        spec: &ShaderSpec,
        params: &P,
        buffers: &[&Tensor],
        workgroups: [u32; 3],
    ) -> Result<()> {
        if buffers.len() != spec.storage.len() {
            return Err(Error::InvalidArgument(format!(
                "{}::{} takes {} storage buffers, {} given",
                spec.file,
                spec.entry,
                spec.storage.len(),
                buffers.len()
            )));
        }
        // A buffer written by a dispatch may not be bound a second time in it.
        for (i, (a, access)) in buffers.iter().zip(&spec.storage).enumerate() {
            if *access == Access::ReadWrite {
                if let Some(j) = (0..buffers.len()).find(|&j| j != i && buffers[j].same_buffer(a)) {
                    return Err(Error::InvalidArgument(format!(
                        "{}::{}: the output at binding {} is also bound at binding {}",
                        spec.file,
                        spec.entry,
                        i + 1,
                        j + 1
                    )));
                }
            }
        }
        let max = self.ctx.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&g| g > max) {
            return Err(Error::InvalidArgument(format!(
                "{}::{}: {workgroups:?} workgroups exceed the adapter's {max} per dimension",
                spec.file, spec.entry
            )));
        }
        if workgroups.contains(&0) {
            return Ok(());
        }
        let pipeline = self.ctx.pipeline(spec)?;
        pipeline.check_uniform::<P>()?;
        let align = self.ctx.limits.min_uniform_buffer_offset_alignment.max(16) as usize;
        let start = self.uniforms.len().div_ceil(align) * align;
        self.uniforms.resize(start, 0);
        self.uniforms.extend_from_slice(bytemuck::bytes_of(params));
        // Uniform bindings are sized in 16-byte steps.
        let end = self.uniforms.len().div_ceil(16) * 16;
        self.uniforms.resize(end, 0);
        self.dispatches.push(PendingDispatch {
            pipeline,
            label: self.label.clone(),
            uniform: start as u64..end as u64,
            buffers: buffers.iter().map(|t| t.buffer_arc().clone()).collect(),
            workgroups,
        });
        Ok(())
    }

    /// Builds the uniform buffer and bind groups: the result can be submitted many times.
    pub fn finish(self) -> Result<Recording> {
        let ctx = self.ctx;
        ctx.scoped("finishing a recording", || {
            let uniforms = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("recording uniforms"),
                size: (self.uniforms.len() as u64).max(16),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            if !self.uniforms.is_empty() {
                ctx.queue.write_buffer(&uniforms, 0, &self.uniforms);
            }
            let dispatches = self
                .dispatches
                .iter()
                .map(|d| {
                    let mut entries = vec![wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                            buffer: &uniforms,
                            offset: d.uniform.start,
                            size: wgpu::BufferSize::new(d.uniform.end - d.uniform.start),
                        }),
                    }];
                    for (i, b) in d.buffers.iter().enumerate() {
                        entries.push(wgpu::BindGroupEntry {
                            binding: i as u32 + 1,
                            resource: b.buffer.as_entire_binding(),
                        });
                    }
                    let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some(d.pipeline.spec.entry),
                        layout: &d.pipeline.layout,
                        entries: &entries,
                    });
                    ReadyDispatch {
                        pipeline: d.pipeline.clone(),
                        label: d.label.clone(),
                        bind_group,
                        workgroups: d.workgroups,
                    }
                })
                .collect::<Vec<_>>();
            let mut stages = self.stages.clone();
            if stages.first().is_none_or(|(_, first)| *first > 0) {
                stages.insert(0, (String::new(), 0));
            }
            let stages: Vec<(String, Range<usize>)> = stages
                .iter()
                .enumerate()
                .map(|(i, (name, start))| {
                    let end = stages.get(i + 1).map_or(dispatches.len(), |s| s.1);
                    (name.clone(), *start..end)
                })
                .filter(|(_, r)| !r.is_empty())
                .collect();
            let timestamps = if self.timestamps && !stages.is_empty() {
                Some(Timestamps::new(ctx, stages.len() as u32))
            } else {
                None
            };
            Ok(Recording {
                dispatches,
                stages,
                timestamps,
                _uniforms: uniforms,
            })
        })
    }

    /// Finishes, submits once and waits.
    pub fn run(self) -> Result<()> {
        let ctx = self.ctx;
        self.finish()?.run(ctx)
    }
}

struct ReadyDispatch {
    pipeline: Arc<Pipeline>,
    label: Arc<str>,
    bind_group: wgpu::BindGroup,
    workgroups: [u32; 3],
}

impl ReadyDispatch {
    fn encode(&self, pass: &mut wgpu::ComputePass) {
        pass.set_pipeline(&self.pipeline.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        let [x, y, z] = self.workgroups;
        pass.dispatch_workgroups(x, y, z);
    }
}

struct Timestamps {
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    count: u32,
}

impl Timestamps {
    fn new(ctx: &GpuContext, stages: u32) -> Self {
        let count = stages * 2;
        let bytes = count as u64 * 8;
        Self {
            queries: ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("stage timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count,
            }),
            resolve: ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamp resolve"),
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            readback: ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamp readback"),
                size: bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            count,
        }
    }
}

/// The wall time of one dispatch run on its own ([`Recording::profile`]).
#[derive(Clone, Debug)]
pub struct DispatchTime {
    /// The recording stage it belongs to (empty before the first named stage).
    pub stage: String,
    /// The layer, where the recording named one ([`Recorder::label`]).
    pub label: String,
    pub workgroups: [u32; 3],
    pub file: &'static str,
    pub entry: &'static str,
    pub ms: f64,
}

/// A finished list of dispatches, ready to be submitted (again and again).
pub struct Recording {
    dispatches: Vec<ReadyDispatch>,
    stages: Vec<(String, Range<usize>)>,
    timestamps: Option<Timestamps>,
    _uniforms: wgpu::Buffer,
}

impl Recording {
    pub fn dispatch_count(&self) -> usize {
        self.dispatches.len()
    }

    /// Encodes every dispatch (one compute pass per stage) and submits one command buffer.
    pub fn submit(&self, ctx: &GpuContext) -> Result<()> {
        submit_all(ctx, &[self])
    }

    fn encode(&self, encoder: &mut wgpu::CommandEncoder) {
        for (i, (name, range)) in self.stages.iter().enumerate() {
            let timestamp_writes =
                self.timestamps
                    .as_ref()
                    .map(|t| wgpu::ComputePassTimestampWrites {
                        query_set: &t.queries,
                        beginning_of_pass_write_index: Some(2 * i as u32),
                        end_of_pass_write_index: Some(2 * i as u32 + 1),
                    });
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(name.as_str()),
                timestamp_writes,
            });
            for d in &self.dispatches[range.clone()] {
                d.encode(&mut pass);
            }
        }
        if let Some(t) = &self.timestamps {
            encoder.resolve_query_set(&t.queries, 0..t.count, &t.resolve, 0);
            encoder.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, t.count as u64 * 8);
        }
    }

    /// Submits and waits for completion.
    pub fn run(&self, ctx: &GpuContext) -> Result<()> {
        self.submit(ctx)?;
        ctx.wait()
    }

    /// Runs every dispatch on its own (one submission each, waited for) and returns its wall
    /// time, in order. For finding where the time goes: each dispatch pays a submission, so the
    /// sum exceeds a normal [`Recording::run`] by the per-submission overhead.
    pub fn profile(&self, ctx: &GpuContext) -> Result<Vec<DispatchTime>> {
        let mut times = Vec::with_capacity(self.dispatches.len());
        for (stage, range) in &self.stages {
            for d in &self.dispatches[range.clone()] {
                let start = std::time::Instant::now();
                ctx.scoped("profiling a dispatch", || {
                    let mut encoder =
                        ctx.device
                            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                                label: Some("profiled dispatch"),
                            });
                    {
                        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                            label: Some(d.pipeline.spec.entry),
                            timestamp_writes: None,
                        });
                        d.encode(&mut pass);
                    }
                    ctx.queue.submit([encoder.finish()]);
                    Ok(())
                })?;
                ctx.wait()?;
                times.push(DispatchTime {
                    stage: stage.clone(),
                    label: d.label.to_string(),
                    workgroups: d.workgroups,
                    file: d.pipeline.spec.file,
                    entry: d.pipeline.spec.entry,
                    ms: start.elapsed().as_secs_f64() * 1e3,
                });
            }
        }
        Ok(times)
    }

    /// GPU time of each named stage in milliseconds, from the last submission's timestamps
    /// (`None` where the adapter has no timestamp queries). Call after the work completed.
    pub fn stage_times(&self, ctx: &GpuContext) -> Result<Option<Vec<(String, f64)>>> {
        let Some(t) = &self.timestamps else {
            return Ok(None);
        };
        let slice = t.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        ctx.wait()?;
        let mapped = rx.recv().map_err(|_| Error::Gpu {
            context: "reading timestamps".into(),
            message: "map callback never ran".into(),
        })?;
        mapped.map_err(|e| Error::Gpu {
            context: "mapping timestamps".into(),
            message: e.to_string(),
        })?;
        let ticks: Vec<u64> = {
            let view = slice.get_mapped_range().map_err(|e| Error::Gpu {
                context: "reading timestamps".into(),
                message: e.to_string(),
            })?;
            bytemuck::cast_slice(&view).to_vec()
        };
        t.readback.unmap();
        let period_ns = ctx.queue.get_timestamp_period() as f64;
        Ok(Some(
            self.stages
                .iter()
                .enumerate()
                .map(|(i, (name, _))| {
                    let dt = ticks[2 * i + 1].wrapping_sub(ticks[2 * i]);
                    (name.clone(), dt as f64 * period_ns * 1e-6)
                })
                .collect(),
        ))
    }
}

/// Encodes several recordings, in order, into one command buffer and submits it (a training
/// step: augmentation, forward, loss, backward and optimiser in one submission).
pub fn submit_all(ctx: &GpuContext, recordings: &[&Recording]) -> Result<()> {
    ctx.scoped("submitting recordings", || {
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("recording"),
            });
        for r in recordings {
            r.encode(&mut encoder);
        }
        ctx.queue.submit([encoder.finish()]);
        Ok(())
    })
}
