//! The tape of a training forward: the tensors it computed, the nodes that computed them, and
//! the gradient buffers of the backward that walks it in reverse.
//!
//! A tensor read by several nodes gets the sum of their gradients: the first gradient written
//! to it overwrites, later ones accumulate, decided once at record time. Gradient buffers go back
//! to a pool as soon as their node has been processed, so the backward needs far less memory
//! than the forward's saved activations.

use std::collections::HashMap;

use crate::error::Result;
use crate::gpu::{GpuContext, Shape, Tensor};
use crate::ops::batch_norm_train::BnMode;
use crate::ops::conv2d::Activation;

/// A handle to a tensor of the tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Act(pub(crate) usize);

pub(crate) enum Node {
    /// `out = act(conv(inputs) + bias)`; the backward needs `out` when `act` is not None.
    Conv {
        layer: usize,
        inputs: Vec<Act>,
        out: Act,
        act: Activation,
    },
    /// `y = act(bn(x) (+ residual))`.
    Bn {
        layer: usize,
        x: Act,
        residual: Option<Act>,
        act: Activation,
        y: Act,
    },
    MaxPool {
        x: Act,
        y: Act,
    },
    Upsample {
        x: Act,
        y: Act,
    },
    GridSample {
        features: Act,
        uv: Act,
        y: Act,
    },
    /// `y = a + b` (SRNet's residual).
    Add {
        a: Act,
        b: Act,
        y: Act,
    },
}

/// The forward of one training step as a tape, with its tensors.
pub struct Tape {
    pub tensors: Vec<Tensor>,
    /// Whether a tensor needs a gradient (graph inputs do not).
    pub(crate) needs_grad: Vec<bool>,
    pub(crate) nodes: Vec<Node>,
    pub(crate) bn_mode: BnMode,
}

impl Tape {
    /// An empty tape whose batch norms run in `bn_mode`.
    pub fn new(bn_mode: BnMode) -> Self {
        Self {
            tensors: Vec::new(),
            needs_grad: Vec::new(),
            nodes: Vec::new(),
            bn_mode,
        }
    }

    /// Registers a tensor the tape does not compute (an input: no gradient).
    pub fn input(&mut self, t: &Tensor) -> Act {
        self.push(t.clone(), false)
    }

    pub(crate) fn push(&mut self, t: Tensor, needs_grad: bool) -> Act {
        self.tensors.push(t);
        self.needs_grad.push(needs_grad);
        Act(self.tensors.len() - 1)
    }

    pub fn get(&self, a: Act) -> &Tensor {
        &self.tensors[a.0]
    }

    pub(crate) fn alloc(&mut self, ctx: &GpuContext, shape: Shape, label: &str) -> Result<Act> {
        let t = Tensor::empty(ctx, shape, label)?;
        Ok(self.push(t, true))
    }

    /// Bytes of every tensor the tape allocated (its inputs excluded).
    pub fn activation_bytes(&self) -> u64 {
        self.tensors
            .iter()
            .zip(&self.needs_grad)
            .filter(|(_, &g)| g)
            .map(|(t, _)| t.shape().bytes())
            .sum()
    }
}

/// Gradient buffers for the backward, pooled by size.
pub(crate) struct GradPool<'a> {
    ctx: &'a GpuContext,
    free: HashMap<usize, Vec<Tensor>>,
    owned: Vec<Tensor>,
}

impl<'a> GradPool<'a> {
    pub(crate) fn take(&mut self, shape: Shape) -> Result<Tensor> {
        if let Some(t) = self.free.get_mut(&shape.len()).and_then(Vec::pop) {
            return t.reshaped(shape);
        }
        let t = Tensor::empty(self.ctx, shape, "gradient")?;
        self.owned.push(t.clone());
        Ok(t)
    }

    pub(crate) fn give(&mut self, t: Tensor) {
        self.free.entry(t.shape().len()).or_default().push(t);
    }
}

/// Where the gradient of each tape tensor lives while the backward is recorded.
pub struct Grads<'a> {
    pub(crate) pool: GradPool<'a>,
    grads: Vec<Option<Tensor>>,
    written: Vec<bool>,
    /// Gradients that outlive the backward (handed out by [`Grads::seed`]): never pooled.
    pinned: Vec<bool>,
}

impl<'a> Grads<'a> {
    pub fn new(ctx: &'a GpuContext, tape: &Tape) -> Self {
        let n = tape.tensors.len();
        Self {
            pool: GradPool {
                ctx,
                free: HashMap::new(),
                owned: Vec::new(),
            },
            grads: vec![None; n],
            written: vec![false; n],
            pinned: vec![false; n],
        }
    }

    /// The gradient buffer of `a` (allocated on first use) and whether a write to it must
    /// accumulate; marks it written.
    pub fn target(&mut self, tape: &Tape, a: Act) -> Result<(Tensor, bool)> {
        if self.grads[a.0].is_none() {
            self.grads[a.0] = Some(self.pool.take(tape.get(a).shape())?);
        }
        let accumulate = self.written[a.0];
        self.written[a.0] = true;
        Ok((
            self.grads[a.0].clone().expect("allocated above"),
            accumulate,
        ))
    }

    /// A gradient buffer that the caller writes (a loss) and that stays allocated.
    pub fn seed(&mut self, tape: &Tape, a: Act) -> Result<(Tensor, bool)> {
        self.pinned[a.0] = true;
        self.target(tape, a)
    }

    pub(crate) fn written_grad(&self, a: Act) -> Option<Tensor> {
        if self.written[a.0] {
            self.grads[a.0].clone()
        } else {
            None
        }
    }

    pub(crate) fn release(&mut self, a: Act) {
        if self.pinned[a.0] {
            return;
        }
        if let Some(t) = self.grads[a.0].take() {
            self.pool.give(t);
        }
    }

    /// Bytes of gradient buffers allocated (after reuse).
    pub fn bytes(&self) -> u64 {
        self.pool.owned.iter().map(|t| t.shape().bytes()).sum()
    }

    /// Keeps the buffers alive (the recording references them).
    pub fn into_buffers(self) -> Vec<Tensor> {
        self.pool.owned
    }
}
