//! One module per kernel family. Each holds the host code that records the dispatch, beside
//! `shaders/<family>.wgsl`, and a plain-Rust f64 CPU reference that the tests compare against.

pub mod activation_grad;
pub mod batch_norm;
pub mod batch_norm_train;
pub mod conv2d;
pub mod conv2d_grad;
pub mod conv2d_tuning;
pub mod elementwise;
pub mod grid_sample;
pub mod grid_sample_grad;
pub mod pool;
pub mod pool_grad;
pub mod upsample;
pub mod upsample_grad;
