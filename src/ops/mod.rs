//! One module per kernel family. Each holds the host code that records the dispatch, beside
//! `shaders/<family>.wgsl`, and a plain-Rust f64 CPU reference that the tests compare against.

pub mod elementwise;
