//! Batch normalisation in its inference form: a per-channel affine map `y = x·scale[c] + shift[c]`
//! with (scale, shift) folded once from the running statistics.

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, KernelProfile, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "batch_norm.wgsl";
const WORKGROUP: u32 = 256;

crate::uniform_struct! {
    struct Params {
        /// Invocations: N · C · segs.
        len: u32,
        /// Invocations per row of the dispatch grid (grid_1d splits large tensors over y).
        row: u32,
        /// H·W: elements of one channel plane.
        plane: u32,
        channels: u32,
        /// Invocations per plane; invocation s of a plane handles elements s, s + segs, ...
        segs: u32,
        /// Elements per invocation: ceil(plane / segs).
        per: u32,
        _pad: [u32; 2],
    }
}

/// Elements one invocation handles: a CPU driver pays for every index computation and
/// per-channel load, so it gets longer runs; a GPU wants many invocations.
fn elements_per_invocation(profile: KernelProfile) -> usize {
    match profile {
        KernelProfile::Cpu => 16,
        KernelProfile::Gpu => 2,
    }
}

/// Per-channel `(scale, shift)` with `scale = gamma / sqrt(var + eps)` and
/// `shift = beta − mean·scale`, computed in f64.
///
/// # Panics
/// If the four slices differ in length (weights are shape-checked when loaded).
pub fn fold_batch_norm(
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let c = gamma.len();
    if beta.len() != c || mean.len() != c || var.len() != c {
        return Err(Error::shape(
            "batch_norm",
            format!(
                "gamma, beta, mean and var have {c}, {}, {} and {} values",
                beta.len(),
                mean.len(),
                var.len()
            ),
        ));
    }
    Ok((0..c)
        .map(|i| {
            let scale = gamma[i] as f64 / (var[i] as f64 + eps as f64).sqrt();
            let shift = beta[i] as f64 - mean[i] as f64 * scale;
            (scale as f32, shift as f32)
        })
        .unzip())
}

/// A batch-norm layer ready for inference: the folded scale and shift live on the GPU.
pub struct BatchNorm {
    scale: Tensor,
    shift: Tensor,
    channels: usize,
}

impl BatchNorm {
    /// From folded per-channel `scale` and `shift` (see [`fold_batch_norm`]).
    pub fn new(ctx: &GpuContext, scale: &[f32], shift: &[f32]) -> Result<Self> {
        if scale.is_empty() || scale.len() != shift.len() {
            return Err(Error::shape(
                "batch_norm",
                format!(
                    "scale and shift need the same, non-zero length; {} and {} given",
                    scale.len(),
                    shift.len()
                ),
            ));
        }
        let shape = Shape::flat(scale.len());
        Ok(Self {
            scale: Tensor::from_data(ctx, shape, scale, "batch_norm scale")?,
            shift: Tensor::from_data(ctx, shape, shift, "batch_norm shift")?,
            channels: scale.len(),
        })
    }

    /// From PyTorch's `weight`, `bias`, `running_mean`, `running_var` and `eps`.
    pub fn from_stats(
        ctx: &GpuContext,
        gamma: &[f32],
        beta: &[f32],
        mean: &[f32],
        var: &[f32],
        eps: f32,
    ) -> Result<Self> {
        let c = gamma.len();
        if beta.len() != c || mean.len() != c || var.len() != c {
            return Err(Error::shape(
                "batch_norm",
                format!(
                    "weight, bias, running_mean and running_var have {c}, {}, {} and {} values",
                    beta.len(),
                    mean.len(),
                    var.len()
                ),
            ));
        }
        let (scale, shift) = fold_batch_norm(gamma, beta, mean, var, eps)?;
        Self::new(ctx, &scale, &shift)
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Records `out = x·scale[c] + shift[c]` for an NCHW `x` with [`Self::channels`] channels.
    pub fn record(&self, rec: &mut Recorder, x: &Tensor, out: &Tensor) -> Result<()> {
        let s = x.shape();
        if s.c != self.channels {
            return Err(Error::shape(
                "batch_norm",
                format!(
                    "input {s} has {} channels, the layer {}",
                    s.c, self.channels
                ),
            ));
        }
        if out.shape() != s {
            return Err(Error::shape(
                "batch_norm",
                format!("output {} differs from input {s}", out.shape()),
            ));
        }
        let plane = s.plane();
        let segs = plane.div_ceil(elements_per_invocation(rec.ctx().profile));
        let len = s.n * s.c * segs;
        let groups = grid_1d(len, WORKGROUP);
        let params = Params {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            plane: plane as u32,
            channels: s.c as u32,
            segs: segs as u32,
            per: plane.div_ceil(segs) as u32,
            _pad: [0; 2],
        };
        let spec = ShaderSpec::new(
            SHADER,
            "batch_norm",
            &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(&spec, &params, &[x, &self.scale, &self.shift, out], groups)
    }
}
