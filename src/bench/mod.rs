//! Benchmarks shared by the CLI (`i2uv bench ...`) and the Criterion benches.

pub mod kernels;
pub mod model;
pub mod train;
