//! Datasets on disk: their formats and the readers that training and evaluation share.
//!
//! - [`format`](mod@format): file names, `meta.json` ([`format::Meta`]), mask, depth and side values;
//! - [`shards`]: label shards (`labels/%05d.safetensors`), built by the writer and read back;
//! - [`freihand`]: FreiHAND's layout (its sets, label files, images);
//! - [`Dataset`]: the samples of either layout, one at a time;
//! - [`Loader`]: shuffled batches on the GPU, with UV maps at the four training scales, decoded
//!   ahead on a worker thread;
//! - [`source`]: where a loader's samples come from ([`SampleSource`]: a dataset, or the
//!   synthetic renderer in the process) and the `--data` argument ([`DataSpec`]).
//!
//! The writer (`synth::writer`) takes its names and header structs from [`format`](mod@format) and
//! [`shards`], and `eval` reads through the same [`shards::ShardFile`] and
//! [`freihand::FreihandLabels`] as the training loader.

pub mod dataset;
pub mod format;
pub mod freihand;
pub mod loader;
pub mod shards;
pub mod source;

pub use dataset::{Dataset, SampleData};
pub use loader::{
    Batch, HostLabels, LoadTiming, Loader, LoaderOptions, UploadPlan, UploadTargets,
    DEFAULT_PREFETCH,
};
pub use source::{DataSpec, SampleSource, DEFAULT_SYNTH_EPOCH};

/// torchvision's ImageNet normalisation of the network's input.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
