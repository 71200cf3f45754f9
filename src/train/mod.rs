//! Training on the same WGSL kernels as inference: backward ops, the paper's losses, Adam, and
//! the training loop.

pub mod augment;
pub mod checkpoint;
pub mod log;
pub mod loss;
pub mod net;
pub mod netcheck;
pub mod optim;
pub mod plot;
pub mod tape;
pub mod trainer;
