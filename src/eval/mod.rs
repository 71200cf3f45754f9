//! Evaluation: FreiHAND's metrics ([`metrics`], docs/conventions.md §6) and the `i2uv eval` driver
//! ([`driver`]) over a dataset on disk, the SR depth evaluation of the paper's Table 3 ([`sr`]), and
//! 2D joints on real photos against MediaPipe's landmarks ([`photos`]).

pub mod driver;
pub mod metrics;
pub mod photos;
pub mod sr;

pub use metrics::{Evaluator, Figure, Report};
