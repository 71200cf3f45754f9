//! The I2UV-HandNet network: configuration, weights, the GPU forward and its CPU twin.

pub mod config;
pub mod layers;
pub mod network;
pub mod parity;
pub mod reference;
pub mod weights;
pub mod widen;

pub use config::{Backbone, ModelConfig};
pub use network::{Forward, HandNet};
pub use weights::Weights;
pub use widen::widen_backbone;
