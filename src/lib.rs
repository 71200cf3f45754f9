//! i2uv: I2UV-HandNet (ICCV 2021) on hand-written WGSL compute shaders, driven through wgpu.
//!
//! The crate is laid out as the method is: [`gpu`] is the engine (context, tensors, the recorder
//! that batches dispatches into one submission, the pipeline cache), [`ops`] holds one module per
//! kernel family, each beside its shader in `shaders/` and its plain-Rust CPU reference.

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
