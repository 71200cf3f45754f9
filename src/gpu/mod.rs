//! The GPU engine: context, tensors, pipeline cache and the dispatch recorder.

pub mod context;
pub mod pipeline;
pub mod recorder;
pub mod shaders;
pub mod tensor;
pub mod uniform;

pub use context::{cpu_driver_threads, GpuContext, KernelProfile, CPU_DRIVER_THREADS_VAR};
pub use pipeline::{Access, ShaderSpec};
pub use recorder::{submit_all, DispatchTime, Recorder, Recording};
pub use tensor::{download_many, Shape, Tensor};
pub use uniform::UniformLayout;

/// Workgroup counts for `len` invocations of `per_group` threads, split over x and y so that no
/// dimension exceeds the 65535 that every adapter allows. Kernels index with
/// `gid.x + gid.y * (num_workgroups.x * per_group)`.
pub fn grid_1d(len: usize, per_group: u32) -> [u32; 3] {
    let groups = len.div_ceil(per_group as usize) as u64;
    if groups <= 65535 {
        [groups as u32, 1, 1]
    } else {
        let y = groups.div_ceil(65535);
        [groups.div_ceil(y) as u32, y as u32, 1]
    }
}
