//! The headless GPU context: adapter choice, device creation and error capture.
//!
//! wgpu reports validation and out-of-memory failures asynchronously; by default it panics on
//! them. Here every fallible GPU call runs inside [`GpuContext::scoped`], which turns them into
//! [`Error`]s, and an uncaptured-error handler stores anything that escapes so it surfaces at the
//! next submission instead of aborting the process.

use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::pipeline::PipelineCache;

/// What kind of processor the adapter is: kernels pick their tile shapes from this.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelProfile {
    /// A CPU rasteriser such as lavapipe: large per-invocation register blocks, no shared memory.
    Cpu,
    /// A real GPU: moderate register tiles and many invocations.
    Gpu,
}

impl KernelProfile {
    /// `I2UV_KERNEL_PROFILE=cpu|gpu` forces a profile, so that the discrete-GPU kernel variants
    /// run (and are tested) on a CPU driver too; unset, the adapter's device type decides.
    pub fn from_env() -> Result<Option<Self>> {
        match std::env::var("I2UV_KERNEL_PROFILE") {
            Err(_) => Ok(None),
            Ok(v) => match v.to_ascii_lowercase().as_str() {
                "" => Ok(None),
                "cpu" => Ok(Some(Self::Cpu)),
                "gpu" => Ok(Some(Self::Gpu)),
                _ => Err(Error::InvalidArgument(format!(
                    "I2UV_KERNEL_PROFILE is '{v}': expected 'cpu' or 'gpu'"
                ))),
            },
        }
    }
}

/// The device and everything built for it. Cloning is cheap (an `Arc`): a reconstructor, a
/// trainer and the application can share one context and its pipeline cache.
#[derive(Clone)]
pub struct GpuContext {
    inner: Arc<ContextInner>,
}

/// What a [`GpuContext`] holds, read through `Deref` (`ctx.device`, `ctx.limits`, ...).
pub struct ContextInner {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    pub features: wgpu::Features,
    pub profile: KernelProfile,
    pub(crate) pipelines: PipelineCache,
    uncaptured: Arc<Mutex<Vec<String>>>,
    pub(crate) memory: Arc<TensorMemory>,
}

/// The bytes of the tensors alive on a context: now, and the most since the last
/// [`GpuContext::reset_peak_memory`]. Counts tensor buffers only (what the network's
/// activations, weights, gradients and optimiser state take), not pipelines or the small
/// uniform and staging buffers.
#[derive(Default, Debug)]
pub struct TensorMemory {
    live: std::sync::atomic::AtomicU64,
    peak: std::sync::atomic::AtomicU64,
}

impl TensorMemory {
    pub(crate) fn allocated(&self, bytes: u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let now = self.live.fetch_add(bytes, Relaxed) + bytes;
        self.peak.fetch_max(now, Relaxed);
    }

    pub(crate) fn freed(&self, bytes: u64) {
        self.live
            .fetch_sub(bytes, std::sync::atomic::Ordering::Relaxed);
    }
}

impl std::ops::Deref for GpuContext {
    type Target = ContextInner;

    fn deref(&self) -> &ContextInner {
        &self.inner
    }
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GpuContext({}, {:?})", self.info.name, self.profile)
    }
}

/// The optional features i2uv uses when an adapter offers them; none is required.
pub const OPTIONAL_FEATURES: wgpu::Features = wgpu::Features::TIMESTAMP_QUERY
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
    .union(wgpu::Features::SHADER_F16)
    .union(wgpu::Features::SUBGROUP);

/// The variable with which Mesa's CPU driver (lavapipe/llvmpipe) sizes its compute thread pool;
/// it is read once, when the driver starts, and other drivers ignore it.
pub const CPU_DRIVER_THREADS_VAR: &str = "LP_NUM_THREADS";

/// The compute threads worth asking lavapipe for while other work shares the cores: two per core,
/// at most its limit of 16.
///
/// lavapipe hands each thread an equal share of a dispatch's workgroups up front, so with one
/// thread per core, a thread that another busy thread preempts (the training loader's renderer)
/// leaves the other core idle until its share is done; with two per core the scheduler fills that
/// core with another share. A process sets [`CPU_DRIVER_THREADS_VAR`] to this before any thread
/// exists, since the environment is process-wide: `i2uv train` does, unless it is set already.
/// A forward alone gains nothing from it (docs/performance.md, "Training step").
pub fn cpu_driver_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (2 * cores).min(16)
}

/// Ranks adapters: real GPUs first, then virtual ones, then CPU rasterisers (lavapipe).
fn preference(info: &wgpu::AdapterInfo) -> u32 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

impl GpuContext {
    /// Opens the adapter named by `WGPU_ADAPTER_NAME` (a case-insensitive substring) and/or
    /// restricted to `WGPU_BACKEND` (e.g. `vulkan`, `metal`, `dx12`) when set, else the best
    /// device available, with a CPU driver such as lavapipe as the fallback.
    pub fn new() -> Result<Self> {
        let name = std::env::var("WGPU_ADAPTER_NAME")
            .ok()
            .filter(|s| !s.is_empty());
        pollster::block_on(Self::with_choice(
            name.as_deref(),
            wgpu::Backends::from_env(),
        ))
    }

    pub async fn with_choice(name: Option<&str>, backends: Option<wgpu::Backends>) -> Result<Self> {
        let backends = backends.unwrap_or(wgpu::Backends::PRIMARY);
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let mut adapters = instance.enumerate_adapters(backends).await;
        if adapters.is_empty() {
            return Err(Error::NoAdapter(format!(
                " for backends {backends:?}: install a Vulkan driver (on Debian: \
                 apt-get install mesa-vulkan-drivers for lavapipe)"
            )));
        }
        if let Some(name) = name {
            let wanted = name.to_lowercase();
            let all: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
            adapters.retain(|a| a.get_info().name.to_lowercase().contains(&wanted));
            if adapters.is_empty() {
                return Err(Error::NoAdapter(format!(
                    " whose name contains '{name}' (WGPU_ADAPTER_NAME); available: {}",
                    all.join(", ")
                )));
            }
        }
        adapters.sort_by_key(|a| preference(&a.get_info()));
        let adapter = adapters.remove(0);
        Self::from_adapter(adapter).await
    }

    async fn from_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("i2uv"),
                required_features: adapter.features() & OPTIONAL_FEATURES,
                // The defaults cap storage bindings far below what the big layers need.
                required_limits: adapter.limits(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::RequestDevice {
                adapter: info.name.clone(),
                message: e.to_string(),
            })?;
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut errors) = sink.lock() {
                errors.push(e.to_string());
            }
        }));
        Ok(Self::assemble(
            device,
            queue,
            uncaptured,
            KernelProfile::from_env()?,
        ))
    }

    /// Wraps a device the application already has (one that also draws, say), so that i2uv's
    /// kernels run beside its own work. i2uv uses what the device was created with: request
    /// [`OPTIONAL_FEATURES`] and the adapter's limits for full speed. The application's
    /// uncaptured-error handler is left alone; i2uv's own calls are captured by error scopes.
    /// A kernel that needs more than the device allows fails with an error when its pipeline
    /// is built.
    pub fn from_wgpu(device: wgpu::Device, queue: wgpu::Queue) -> Self {
        Self::assemble(device, queue, Arc::default(), None)
    }

    fn assemble(
        device: wgpu::Device,
        queue: wgpu::Queue,
        uncaptured: Arc<Mutex<Vec<String>>>,
        profile: Option<KernelProfile>,
    ) -> Self {
        let info = device.adapter_info();
        let profile = profile.unwrap_or(if info.device_type == wgpu::DeviceType::Cpu {
            KernelProfile::Cpu
        } else {
            KernelProfile::Gpu
        });
        Self {
            inner: Arc::new(ContextInner {
                limits: device.limits(),
                features: device.features(),
                device,
                queue,
                info,
                profile,
                pipelines: PipelineCache::default(),
                uncaptured,
                memory: Arc::default(),
            }),
        }
    }

    /// Runs `f` inside validation and out-of-memory error scopes; a GPU error raised by
    /// anything `f` does comes back as an [`Error`] naming `context`.
    pub fn scoped<T>(&self, context: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = f();
        let validation = pollster::block_on(validation.pop());
        let oom = pollster::block_on(oom.pop());
        if let Some(e) = oom {
            return Err(Error::OutOfMemory {
                context: format!("{context} ({e})"),
            });
        }
        if let Some(e) = validation {
            return Err(Error::Validation {
                context: context.to_string(),
                message: e.to_string(),
            });
        }
        self.take_uncaptured(context)?;
        result
    }

    /// Reports errors that escaped every scope (for example from another thread).
    pub fn take_uncaptured(&self, context: &str) -> Result<()> {
        let mut errors = self.uncaptured.lock().map_err(|_| Error::Gpu {
            context: context.to_string(),
            message: "error sink poisoned".into(),
        })?;
        if errors.is_empty() {
            return Ok(());
        }
        let message = errors.join("; ");
        errors.clear();
        Err(Error::Gpu {
            context: context.to_string(),
            message,
        })
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu {
                context: "waiting for the device".into(),
                message: e.to_string(),
            })
    }

    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Bytes of the tensors alive now.
    pub fn live_memory(&self) -> u64 {
        self.memory.live.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The most bytes of tensors alive at once since the context was made or the last
    /// [`GpuContext::reset_peak_memory`].
    pub fn peak_memory(&self) -> u64 {
        self.memory.peak.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Starts a new peak from what is alive now.
    pub fn reset_peak_memory(&self) {
        self.memory
            .peak
            .store(self.live_memory(), std::sync::atomic::Ordering::Relaxed);
    }

    /// Largest storage binding: a tensor must fit in one.
    pub fn max_binding_bytes(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }

    /// The subgroup size when subgroup operations are enabled and every subgroup has the same
    /// size (lavapipe: 8); kernels that exchange values across a subgroup are written for it.
    pub fn subgroup_size(&self) -> Option<u32> {
        let (min, max) = (self.info.subgroup_min_size, self.info.subgroup_max_size);
        (self.features.contains(wgpu::Features::SUBGROUP) && min == max).then_some(min)
    }

    /// A readable description: adapter, backend, driver and the limits kernels care about.
    pub fn describe(&self) -> String {
        let i = &self.info;
        let l = &self.limits;
        format!(
            "adapter:   {} ({:?}, vendor {:#06x}, device {:#06x})\n\
             backend:   {:?}\n\
             driver:    {} {}\n\
             profile:   {:?} kernels\n\
             features:  timestamps {}, shader-f16 {}, subgroups of {}\n\
             limits:    max_buffer_size {} MiB, max_storage_buffer_binding_size {} MiB,\n\
             \x20          max_storage_buffers_per_shader_stage {}, max_uniform_buffer_binding_size {} KiB,\n\
             \x20          max_compute_workgroup_storage_size {} KiB, max_compute_invocations_per_workgroup {},\n\
             \x20          max_compute_workgroup_size {}x{}x{}, max_compute_workgroups_per_dimension {},\n\
             \x20          min_uniform_buffer_offset_alignment {}",
            i.name,
            i.device_type,
            i.vendor,
            i.device,
            i.backend,
            i.driver,
            i.driver_info,
            self.profile,
            self.has_timestamps(),
            self.features.contains(wgpu::Features::SHADER_F16),
            self.subgroup_size()
                .map_or_else(|| "no fixed size".to_string(), |n| n.to_string()),
            l.max_buffer_size >> 20,
            l.max_storage_buffer_binding_size >> 20,
            l.max_storage_buffers_per_shader_stage,
            l.max_uniform_buffer_binding_size >> 10,
            l.max_compute_workgroup_storage_size >> 10,
            l.max_compute_invocations_per_workgroup,
            l.max_compute_workgroup_size_x,
            l.max_compute_workgroup_size_y,
            l.max_compute_workgroup_size_z,
            l.max_compute_workgroups_per_dimension,
            l.min_uniform_buffer_offset_alignment,
        )
    }
}
