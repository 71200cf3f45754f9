//! One module per kernel family. Each holds the host code that records the dispatch, beside
//! `shaders/<family>.wgsl`, and a plain-Rust f64 CPU reference that the tests compare against.

pub mod batch_norm;
pub mod conv2d;
pub mod elementwise;
pub mod grid_sample;
pub mod pool;
pub mod upsample;
