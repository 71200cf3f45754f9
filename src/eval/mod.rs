//! Evaluation: FreiHAND's metrics ([`metrics`], docs/conventions.md §6) and the `i2uv eval` driver
//! ([`driver`]) over a dataset on disk, and the SR depth evaluation of the paper's Table 3 ([`sr`]).

pub mod driver;
pub mod metrics;
pub mod sr;

pub use metrics::{Evaluator, Figure, Report};
