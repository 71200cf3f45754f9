//! The conv tuning policy: which method ([`Method`]) and register block ([`Tile`]) a conv layer
//! runs with, per shape and adapter kind ([`KernelProfile`]). `ops::conv2d` records the
//! dispatches; everything here only decides, so a different adapter means a different choice
//! here and the same kernels there.

use crate::error::{Error, Result};
use crate::gpu::{GpuContext, KernelProfile, Shape};
use crate::ops::conv2d::Conv2dDesc;

/// How a layer computes its convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// `shaders/conv2d.wgsl`: every multiply-add of the definition.
    Direct,
    /// `shaders/conv2d_winograd.wgsl`, for 3×3 stride-1 padding-1 layers: Winograd's
    /// F(4×4, 3×3), 36 multiply-adds per 4×4 outputs and input channel instead of 144. It reads
    /// the direct packing and transforms the weights as it goes, so inputs it does not take fall
    /// back to the direct kernel on the same weights.
    Winograd,
    /// `shaders/conv2d_pointwise.wgsl`, for 1×1 layers without padding: every multiply-add, in
    /// a block of many output channels × 8 pixels whose weight loads the lanes of a subgroup
    /// share. It reads the direct packing.
    Pointwise,
}

/// The subgroup size the Winograd kernel, and the direct kernel's shared weight loads, are
/// written for.
pub const WINOGRAD_SUBGROUP: u32 = 8;

/// Whether `groups` pixel groups fill whole subgroups of 8 well enough to pad them: padding
/// lanes compute and throw away their work, so at most a fifth of them (the 8×8 maps of the
/// last ResNet stage at batch 1 have 4 groups, which would be half padding).
pub(crate) fn fills_subgroups(groups: usize) -> bool {
    groups % WINOGRAD_SUBGROUP as usize == 0 || groups >= 32
}

/// Dispatches smaller than this run the direct kernel without shared weight loads: below it
/// (the decoder heads) sharing is slower on lavapipe, above it faster (docs/performance.md).
pub(crate) const SHARED_MIN_INVOCATIONS: usize = 256;

/// Whether the direct kernel on this adapter shares each subgroup's weight loads
/// (`SHARE` in conv2d.wgsl): CPU adapters with subgroups of 8 (lavapipe), where every storage
/// load is a loop over the lanes.
pub fn shares_weights_on(profile: KernelProfile, subgroup_size: Option<u32>) -> bool {
    profile == KernelProfile::Cpu && subgroup_size == Some(WINOGRAD_SUBGROUP)
}

/// The Winograd kernel's fixed block: 16 channels × 8 columns × 4 rows, two 4×4 tiles side by
/// side (`TW` = 2 in the shader), 1152 accumulators. A wider block is a little faster on large
/// maps but takes lavapipe minutes to compile, so the kernel has one block and no variants but
/// the workgroup size (docs/performance.md).
pub const WINOGRAD_TILE: Tile = Tile {
    cv: 4,
    units: 4,
    wg: 32,
};

/// Tiles of 4×4 outputs side by side per invocation of the Winograd kernel ([`WINOGRAD_TILE`]).
pub(crate) const WINOGRAD_TILES: usize = 2;

/// The Winograd kernel's pixel groups (4 rows × 4·[`WINOGRAD_TILES`] columns) of an n × oh × ow
/// output.
pub(crate) fn winograd_groups(n: usize, oh: usize, ow: usize) -> usize {
    n * oh.div_ceil(WINOGRAD_TILE.units) * ow.div_ceil(4 * WINOGRAD_TILES)
}

impl Method {
    /// The method for `desc` on the context's adapter ([`Method::preferred`]).
    pub fn choose(ctx: &GpuContext, desc: &Conv2dDesc) -> Method {
        Self::preferred(ctx.profile, ctx.subgroup_size(), desc)
    }

    /// Winograd where it applies on CPU adapters with subgroups of 8 (lavapipe), where the
    /// direct kernel's multiply-adds are much of its time; a real GPU keeps the direct kernel.
    pub fn preferred(
        profile: KernelProfile,
        subgroup_size: Option<u32>,
        desc: &Conv2dDesc,
    ) -> Method {
        let subgroups = subgroup_size == Some(WINOGRAD_SUBGROUP);
        let lavapipe = profile == KernelProfile::Cpu && subgroups;
        // Narrower layers (the heads) would waste most of its 16-channel block.
        if lavapipe && desc.cout >= 16 && Method::Winograd.applies(desc) {
            Method::Winograd
        } else if lavapipe && pointwise_vecs(desc.cout).is_some() && Method::Pointwise.applies(desc)
        {
            Method::Pointwise
        } else {
            Method::Direct
        }
    }

    /// Whether the method can compute `desc` (the direct one computes every shape).
    pub fn applies(self, desc: &Conv2dDesc) -> bool {
        match self {
            Method::Direct => true,
            Method::Winograd => desc.kernel == 3 && desc.stride == 1 && desc.pad == 1,
            Method::Pointwise => desc.kernel == 1 && desc.pad == 0,
        }
    }
}

/// The pointwise kernel's output-channel vec4s per invocation (`NV`) for `cout` channels: 16
/// (64 channels) where the layer fills them, else 8; `None` for layers narrower than 32
/// channels, which would waste most of the block.
pub fn pointwise_vecs(cout: usize) -> Option<usize> {
    match cout {
        64.. => Some(16),
        32.. => Some(8),
        _ => None,
    }
}

/// The register block of one invocation: `cv` vec4s of output channels (1..=4, fixed when the
/// weights are packed) by `units` runs of 8 output pixels (1..=4), in workgroups of `wg`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tile {
    pub cv: usize,
    pub units: usize,
    pub wg: u32,
}

impl Tile {
    /// The block for `desc` computed by `method` on an adapter of kind `profile`.
    pub fn for_method(profile: KernelProfile, desc: &Conv2dDesc, method: Method) -> Tile {
        match method {
            Method::Winograd => WINOGRAD_TILE,
            // The direct block: it fixes the packing, which the pointwise kernel reads too.
            Method::Direct | Method::Pointwise => Self::choose(profile, desc),
        }
    }

    /// Never more channel vec4s than the layer has channels: the heads (3 channels) get one.
    fn channel_vecs(desc: &Conv2dDesc) -> usize {
        desc.cout.div_ceil(4).min(4)
    }

    /// The block of the direct kernel for `desc` on an adapter of kind `profile`.
    pub fn choose(profile: KernelProfile, desc: &Conv2dDesc) -> Tile {
        let cv = Self::channel_vecs(desc);
        match profile {
            // lavapipe: loads cost far more than FMAs, but every accumulator lives in the spill
            // area, so the block is as large as it pays: 256 accumulators (16 channels × 2 rows
            // × 8 pixels), more rows where the channel block is narrow. Kernels of 5×5 and more
            // hold longer input windows, and do best with 8 channels × 3 rows.
            KernelProfile::Cpu if desc.kernel >= 5 && desc.stride == 1 => {
                let cv = cv.min(2);
                Tile {
                    cv,
                    units: if cv == 2 { 3 } else { 4 },
                    wg: 32,
                }
            }
            KernelProfile::Cpu => Tile {
                cv,
                units: (8 / cv).min(4),
                wg: 32,
            },
            // A real GPU: small blocks (at most 8 channels × 8 pixels), many invocations.
            KernelProfile::Gpu => Tile {
                cv: cv.min(2),
                units: 1,
                wg: 64,
            },
        }
    }

    /// Invocations of the vectorised kernel for an output `out` of `cout` channels.
    pub fn invocations(&self, out: Shape, cout: usize) -> usize {
        out.n * out.h.div_ceil(self.units) * out.w.div_ceil(8) * cout.div_ceil(4 * self.cv)
    }

    /// The block for a small output: smaller workgroups until there are enough of them to keep
    /// every core busy (lavapipe runs a workgroup on one thread). Fewer rows per invocation
    /// would add workgroups too, but cost as much in efficiency as they gain in parallelism.
    pub fn fitted(self, out: Shape, cout: usize) -> Tile {
        const WORKGROUPS: usize = 8;
        let mut t = self;
        while t.wg > 8 && t.invocations(out, cout) < WORKGROUPS * t.wg as usize {
            t.wg /= 2;
        }
        t
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if !(1..=4).contains(&self.cv) || !(1..=4).contains(&self.units) {
            return Err(Error::InvalidArgument(format!(
                "conv2d: invalid tile {self:?}: cv (output-channel vec4s) and units (rows of 8 pixels) must be 1 to 4"
            )));
        }
        if self.wg == 0 || self.wg > 256 || self.wg % 8 != 0 {
            return Err(Error::InvalidArgument(format!(
                "conv2d: invalid workgroup size in {self:?}: a multiple of 8 up to 256"
            )));
        }
        Ok(())
    }
}
