//! Host-side tensors and the helpers the CPU references and tests share.

use crate::error::{Error, Result};
use crate::shape::Shape;

/// An f32 NCHW tensor in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub shape: Shape,
    pub data: Vec<f32>,
}

impl HostTensor {
    pub fn new(shape: Shape, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.len(), data.len());
        Self { shape, data }
    }

    pub fn zeros(shape: Shape) -> Self {
        Self::new(shape, vec![0.0; shape.len()])
    }

    /// Uniform values in [lo, hi).
    pub fn uniform(shape: Shape, lo: f32, hi: f32, rng: &mut Rng) -> Self {
        Self::new(
            shape,
            (0..shape.len()).map(|_| rng.uniform(lo, hi)).collect(),
        )
    }

    pub fn normal(shape: Shape, std: f32, rng: &mut Rng) -> Self {
        Self::new(
            shape,
            (0..shape.len()).map(|_| rng.normal() * std).collect(),
        )
    }

    /// The values widened to f64 (what the CPU references take).
    pub fn to_f64(&self) -> Vec<f64> {
        self.data.iter().map(|&v| v as f64).collect()
    }

    /// A tensor of f64 values rounded to f32.
    pub fn from_f64(shape: Shape, data: &[f64]) -> Self {
        Self::new(shape, data.iter().map(|&v| v as f32).collect())
    }

    #[inline]
    pub fn index(&self, n: usize, c: usize, y: usize, x: usize) -> usize {
        ((n * self.shape.c + c) * self.shape.h + y) * self.shape.w + x
    }

    #[inline]
    pub fn at(&self, n: usize, c: usize, y: usize, x: usize) -> f32 {
        self.data[self.index(n, c, y, x)]
    }
}

/// ‖a − b‖₂ / ‖b‖₂, the figure tests bound. Non-finite values anywhere give infinity, so an
/// element left at its NaN poison fails every bound.
pub fn relative_l2(actual: &[f32], expected: &[f32]) -> f64 {
    if actual.len() != expected.len() {
        return f64::INFINITY;
    }
    let mut diff = 0.0f64;
    let mut norm = 0.0f64;
    for (&a, &e) in actual.iter().zip(expected) {
        if !a.is_finite() || !e.is_finite() {
            return f64::INFINITY;
        }
        diff += (a as f64 - e as f64).powi(2);
        norm += (e as f64).powi(2);
    }
    if norm == 0.0 {
        return if diff == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (diff / norm).sqrt()
}

/// Errors unless `actual` matches `expected` within `tolerance` relative L2.
pub fn check_close(what: &str, actual: &[f32], expected: &[f32], tolerance: f64) -> Result<f64> {
    let err = relative_l2(actual, expected);
    if err <= tolerance {
        Ok(err)
    } else {
        let first_bad = actual
            .iter()
            .zip(expected)
            .position(|(a, e)| !a.is_finite() || (a - e).abs() > 1e-3 * (1.0 + e.abs()));
        Err(Error::InvalidArgument(format!(
            "{what}: relative L2 error {err:.3e} exceeds {tolerance:.1e} (first differing element: {})",
            first_bad.map_or("none".to_string(), |i| format!(
                "#{i}, got {} expected {}",
                actual[i], expected[i]
            ))
        )))
    }
}

/// A small, fast, seedable generator (SplitMix64) so tests and initialisation are reproducible
/// without a dependency.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9e37_79b9_7f4a_7c15)
    }

    /// The generator's whole state (for checkpoints); [`Rng::from_state`] restores it.
    pub fn state(&self) -> u64 {
        self.0
    }

    pub fn from_state(state: u64) -> Self {
        Self(state)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f64() as f32
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.next_f64().max(1e-300);
        let u2 = self.next_f64();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }
}

/// SplitMix64's finaliser: a bijective mix of 64 bits.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}
