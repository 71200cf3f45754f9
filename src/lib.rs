//! i2uv: I2UV-HandNet (ICCV 2021) on hand-written WGSL compute shaders, driven through wgpu.
//!
//! One RGB photo of a hand in, a 3D hand mesh out: the network predicts a UV position map of the
//! hand's surface, and the template's vertices and 21 joints are sampled from it.
//!
//! - **Inference**: [`HandReconstructor`] (built once from a [`GpuContext`] and [`Weights`], then
//!   [`HandReconstructor::reconstruct`] per batch of [`Frame`]s), [`HandTracker`] for video; the
//!   [`infer`] module's docs hold an example and the output units.
//! - **Evaluation**: [`eval`] (FreiHAND's metrics on a dataset, SRNet's depth error, 2D joints
//!   on photos against landmarks).
//! - **Training** on the same kernels: [`train`] (tape, backward ops, losses, AdamW, the
//!   trainer), with data from the renderer in [`synth`] and the hand template in [`hand`].
//! - **Kernels**: [`gpu`] is the engine (context, tensors, the recorder that batches dispatches
//!   into one submission, the pipeline cache); [`ops`] holds one module per kernel family, each
//!   beside its shader in `shaders/` and its plain-Rust f64 CPU reference; [`gradcheck`] checks
//!   every backward op against its references.
//!
//! Conventions (tensor layout, weight names, UV values, joints, metrics) are in the repository's
//! `docs/conventions.md`; where the code lives, in `ARCHITECTURE.md`.

#[cfg(feature = "cli")]
pub mod bench;
#[cfg(feature = "cli")]
pub mod cli;
pub mod cpu;
pub mod data;
pub mod error;
pub mod eval;
pub mod gpu;
pub mod gradcheck;
pub mod hand;
pub mod infer;
pub mod io;
pub mod model;
pub mod ops;
pub mod shape;
pub mod synth;
pub mod train;

pub use error::{Error, Result};
pub use gpu::{GpuContext, Recorder, Recording, Tensor};
pub use hand::{CropBox, HandModel, Intrinsics, Side};
pub use infer::{
    Camera, Frame, Hand, HandReconstructor, HandTracker, ReconstructorBuilder, TrackerOptions,
};
pub use model::Weights;
pub use shape::Shape;

/// The README's Rust examples, compiled as doctests so that they stay true.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeExamples;
