//! Shared test set-up. GPU tests need an adapter: with none, they fail loudly (never skip).
#![allow(dead_code)]

use std::sync::OnceLock;

use i2uv::cpu::{HostTensor, Rng};
use i2uv::{GpuContext, Shape, Tensor};

/// One context per test binary (device creation and shader compiles are not free).
pub fn ctx() -> &'static GpuContext {
    static CTX: OnceLock<GpuContext> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(e) => panic!(
            "GPU tests need an adapter (CI uses lavapipe: apt-get install mesa-vulkan-drivers): {e}"
        ),
    })
}

pub fn rng(seed: u64) -> Rng {
    Rng::new(seed)
}

/// A random host tensor, never zeros: values in [-1, 1) plus an offset to avoid sign symmetry.
pub fn random(shape: Shape, rng: &mut Rng) -> HostTensor {
    HostTensor::uniform(shape, -1.0, 1.0, rng)
}

pub fn upload(host: &HostTensor) -> Tensor {
    Tensor::from_host(ctx(), host, "test input").expect("upload")
}

/// An output tensor poisoned with NaN, so any element a kernel leaves unwritten fails the test.
pub fn poisoned(shape: Shape) -> Tensor {
    Tensor::filled(ctx(), shape, f32::NAN, "poisoned output").expect("allocate")
}

pub fn assert_close(what: &str, actual: &[f32], expected: &[f32], tolerance: f64) {
    if let Err(e) = i2uv::cpu::check_close(what, actual, expected, tolerance) {
        panic!("{e}");
    }
}
