//! 2D convolution (zero padding, square kernels, stride 1 or 2) with a fused epilogue:
//! `y = act(acc * scale[co] + shift[co] (+ residual))`, which covers a conv bias, a folded
//! BatchNorm, the residual add of a ResNet block and the ReLU / sigmoid that follow.
//!
//! The input may be given as up to three tensors that are read as if concatenated along C (the
//! decoder's fuse convs), without materialising the concatenation.
//!
//! The kernel (`shaders/conv2d.wgsl`) is a direct convolution where each invocation holds a
//! register block of `4·cv` output channels × `units` runs of 8 output pixels; the block shape is
//! a per-adapter choice ([`Tile::choose`]) passed as shader constants. Weights are packed once, at
//! creation, so that the output channels of a block are contiguous vec4s. Inputs or outputs whose
//! width is not a multiple of 4 go to a simpler kernel (`shaders/conv2d_generic.wgsl`).
//!
//! On lavapipe, 3×3 stride-1 layers of 16 or more output channels take Winograd's minimal
//! filtering F(4×4, 3×3) instead (`shaders/conv2d_winograd.wgsl`, [`Method`]): 36 multiply-adds
//! per 4×4 outputs and input channel instead of 144, transforming the direct packing's weights
//! as it goes. Benchmarks still count the direct conv's multiply-adds (effective GFLOP/s). 1×1
//! layers of 32 or more output channels take the pointwise kernel there
//! (`shaders/conv2d_pointwise.wgsl`): 64 output channels × 8 pixels per invocation, reading the
//! direct packing.

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::ops::conv2d_tuning::{
    fills_subgroups, winograd_groups, SHARED_MIN_INVOCATIONS, WINOGRAD_TILES,
};
pub use crate::ops::conv2d_tuning::{
    pointwise_vecs, shares_weights_on, Method, Tile, WINOGRAD_SUBGROUP, WINOGRAD_TILE,
};

const SHADER: &str = "conv2d.wgsl";
const GENERIC: &str = "conv2d_generic.wgsl";
const WINOGRAD: &str = "conv2d_winograd.wgsl";
const POINTWISE: &str = "conv2d_pointwise.wgsl";
/// Most inputs one conv reads as a channel concatenation.
pub const MAX_INPUTS: usize = 3;
/// Largest supported kernel size.
pub const MAX_KERNEL: usize = 9;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    None,
    Relu,
    Sigmoid,
}

impl Activation {
    fn code(self) -> u32 {
        match self {
            Activation::None => 0,
            Activation::Relu => 1,
            Activation::Sigmoid => 2,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dDesc {
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl Conv2dDesc {
    /// Output height and width for an `h × w` input (0 where the kernel does not fit).
    pub fn output_hw(&self, h: usize, w: usize) -> (usize, usize) {
        let out = |x: usize| {
            let span = x + 2 * self.pad;
            if self.stride == 0 || span < self.kernel {
                0
            } else {
                (span - self.kernel) / self.stride + 1
            }
        };
        (out(h), out(w))
    }

    /// Multiply-adds for an input of `n × cin × h × w`.
    pub fn macs(&self, n: usize, h: usize, w: usize) -> u64 {
        let (oh, ow) = self.output_hw(h, w);
        (n * self.cout * oh * ow) as u64 * (self.cin * self.kernel * self.kernel) as u64
    }

    fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(format!("conv2d {self:?}: {m}")));
        if self.cin == 0 || self.cout == 0 {
            return bad("channel counts must be at least 1".into());
        }
        if self.kernel == 0 || self.kernel > MAX_KERNEL {
            return bad(format!("kernel size must be 1..={MAX_KERNEL}"));
        }
        if !(1..=2).contains(&self.stride) {
            return bad("stride must be 1 or 2".into());
        }
        if self.pad >= self.kernel {
            return bad("padding must be smaller than the kernel".into());
        }
        Ok(())
    }
}

/// Host parameters. weight is OIHW [cout, cin, k, k]; the epilogue is
/// `y = act(acc * scale[co] + shift[co] (+ residual))`. A conv bias is shift with scale 1; a folded BN gives both.
#[derive(Clone, Debug)]
pub struct Conv2dParams {
    pub desc: Conv2dDesc,
    pub weight: Vec<f32>,
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
    pub activation: Activation,
}

impl Conv2dParams {
    /// A plain conv with an optional bias (scale 1, shift = bias or 0).
    pub fn with_bias(
        desc: Conv2dDesc,
        weight: Vec<f32>,
        bias: Option<Vec<f32>>,
        activation: Activation,
    ) -> Self {
        let shift = bias.unwrap_or_else(|| vec![0.0; desc.cout]);
        Self {
            desc,
            weight,
            scale: vec![1.0; desc.cout],
            shift,
            activation,
        }
    }

    fn validate(&self) -> Result<()> {
        let d = &self.desc;
        d.validate()?;
        let expected = d.cout * d.cin * d.kernel * d.kernel;
        if self.weight.len() != expected {
            return Err(Error::InvalidArgument(format!(
                "conv2d {d:?}: weight has {} values, expected {expected} = [{}, {}, {}, {}] (OIHW)",
                self.weight.len(),
                d.cout,
                d.cin,
                d.kernel,
                d.kernel
            )));
        }
        for (name, v) in [("scale", &self.scale), ("shift", &self.shift)] {
            if v.len() != d.cout {
                return Err(Error::InvalidArgument(format!(
                    "conv2d {d:?}: {name} has {} values, expected cout = {}",
                    v.len(),
                    d.cout
                )));
            }
        }
        Ok(())
    }
}

crate::uniform_struct! {
    /// The vectorised kernels' parameters: `Params` in `shaders/include/conv2d_io.wgsl`.
    struct Params {
        h: u32,
        w: u32,
        oh: u32,
        ow: u32,
        cin: u32,
        cout: u32,
        n: u32,
        c0: u32,
        c1: u32,
        c2: u32,
        cols: u32,
        blocks: u32,
        groups: u32,
        invocations: u32,
        row: u32,
        shift_at: u32,
        /// The epilogue at run time, which the Winograd and pointwise kernels read (the direct one
        /// compiles it in).
        act: u32,
        res: u32,
        _pad: [u32; 2],
    }
}

crate::uniform_struct! {
    struct GenericParams {
        h: u32,
        w: u32,
        oh: u32,
        ow: u32,
        cin: u32,
        cout: u32,
        n: u32,
        c0: u32,
        c1: u32,
        c2: u32,
        pixels: u32,
        invocations: u32,
        row: u32,
        shift_at: u32,
        _pad: [u32; 2],
    }
}

/// The GPU layer: weights packed once at creation in whatever layout the kernel wants.
pub struct Conv2d {
    desc: Conv2dDesc,
    activation: Activation,
    tile: Tile,
    method: Method,
    /// Whether `record` may shrink the workgroups for small outputs (not with an explicit tile).
    adapt: bool,
    /// [cout / cob][cin][k][k][cob] with cob = 4·tile.cv, zero-padded in cout.
    weight: Tensor,
    /// cblocks·cob scales, then as many shifts.
    epilogue: Tensor,
    /// Whether the direct kernel may share weight loads across subgroups
    /// ([`shares_weights_on`]); [`Conv2d::shares_weights`] decides per input.
    share: bool,
}

impl Conv2d {
    /// The layer with the adapter's method ([`Method::choose`]) and register block.
    pub fn new(ctx: &GpuContext, params: &Conv2dParams) -> Result<Self> {
        let method = Method::choose(ctx, &params.desc);
        let tile = Tile::for_method(ctx.profile, &params.desc, method);
        let mut layer = Self::with_method(ctx, params, tile, method)?;
        layer.adapt = true;
        Ok(layer)
    }

    /// Like [`Conv2d::new`] with the direct method and an explicit register block (benchmarks
    /// and tests).
    pub fn with_tile(ctx: &GpuContext, params: &Conv2dParams, tile: Tile) -> Result<Self> {
        Self::with_method(ctx, params, tile, Method::Direct)
    }

    /// An explicit method and register block. [`Method::Winograd`] takes only the workgroup
    /// size from `tile`; its block is [`WINOGRAD_TILE`].
    pub fn with_method(
        ctx: &GpuContext,
        params: &Conv2dParams,
        tile: Tile,
        method: Method,
    ) -> Result<Self> {
        params.validate()?;
        tile.validate()?;
        let tile = match method {
            Method::Direct | Method::Pointwise => tile,
            Method::Winograd => Tile {
                wg: tile.wg,
                ..WINOGRAD_TILE
            },
        };
        let cob = 4 * tile.cv;
        if method == Method::Pointwise {
            Self::check_pointwise(ctx, &params.desc, tile)?;
        }
        if method == Method::Winograd {
            Self::check_winograd(ctx, &params.desc)?;
        }
        let (packed, epi) = pack(params, cob);
        let weight = Tensor::from_data(ctx, Shape::flat(packed.len()), &packed, "conv2d weight")?;
        let epilogue = Tensor::from_data(ctx, Shape::flat(epi.len()), &epi, "conv2d epilogue")?;
        Ok(Self {
            desc: params.desc,
            activation: params.activation,
            tile,
            method,
            adapt: false,
            weight,
            epilogue,
            share: shares_weights_on(ctx.profile, ctx.subgroup_size()),
        })
    }

    /// The Winograd kernel needs a 3×3 stride-1 layer with padding 1 and subgroups of 8.
    fn check_winograd(ctx: &GpuContext, desc: &Conv2dDesc) -> Result<()> {
        if !Method::Winograd.applies(desc) {
            return Err(Error::InvalidArgument(format!(
                "conv2d {desc:?}: the Winograd method needs a 3×3 kernel, stride 1 and padding 1"
            )));
        }
        if ctx.subgroup_size() != Some(WINOGRAD_SUBGROUP) {
            return Err(Error::InvalidArgument(format!(
                "conv2d {desc:?}: the Winograd kernel needs subgroups of {WINOGRAD_SUBGROUP}; \
                 the adapter has {}",
                ctx.subgroup_size()
                    .map_or_else(|| "none of a fixed size".to_string(), |n| n.to_string())
            )));
        }
        Ok(())
    }

    /// The pointwise kernel needs subgroups of 8, a layer it applies to and the direct packing it
    /// reads, that of 16-channel blocks.
    fn check_pointwise(ctx: &GpuContext, desc: &Conv2dDesc, tile: Tile) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(format!("conv2d {desc:?}: {m}")));
        if !Method::Pointwise.applies(desc) {
            return bad("the pointwise method needs a 1×1 kernel without padding".into());
        }
        if ctx.subgroup_size() != Some(WINOGRAD_SUBGROUP) {
            return bad(format!(
                "the pointwise kernel needs subgroups of {WINOGRAD_SUBGROUP}; the adapter has {}",
                ctx.subgroup_size()
                    .map_or_else(|| "none of a fixed size".to_string(), |n| n.to_string())
            ));
        }
        if tile.cv != 4 {
            return bad(format!(
                "the pointwise kernel reads 16-channel blocks; tile {tile:?} packs {}",
                4 * tile.cv
            ));
        }
        if pointwise_vecs(desc.cout).is_none() {
            return bad("the pointwise kernel needs at least 32 output channels".into());
        }
        Ok(())
    }

    /// Switches the direct kernel's shared weight loads on or off (tests and benchmarks; by
    /// default they follow [`shares_weights_on`]). On needs subgroups of 8.
    pub fn with_shared_weights(mut self, ctx: &GpuContext, on: bool) -> Result<Self> {
        if on && ctx.subgroup_size() != Some(WINOGRAD_SUBGROUP) {
            return Err(Error::InvalidArgument(format!(
                "conv2d {:?}: shared weight loads need subgroups of {WINOGRAD_SUBGROUP}",
                self.desc
            )));
        }
        self.share = on;
        Ok(self)
    }

    /// Whether [`Conv2d::record`] runs the direct kernel with shared weight loads for `input`
    /// (`Conv2d::shares_with` at the launch block's rows).
    pub fn shares_weights(&self, input: Shape) -> bool {
        self.launch_method(input) == Method::Direct
            && self.shares_with(input, self.launch_tile(input).units)
    }

    /// Whether the direct kernel with `units` rows per invocation would share weight loads for
    /// `input`: the layer shares, the input takes the vectorised kernel, the kernel is wider
    /// than 1×1 (a 1×1 row has only CV weight vec4s; sharing them is slower),
    /// the pixel groups fill whole subgroups ([`fills_subgroups`]), and the dispatch is not
    /// tiny ([`SHARED_MIN_INVOCATIONS`]).
    fn shares_with(&self, input: Shape, units: usize) -> bool {
        if !self.share || self.desc.kernel == 1 || !self.is_fast_path(input) {
            return false;
        }
        let (oh, ow) = self.desc.output_hw(input.h, input.w);
        let groups = input.n * oh.div_ceil(units) * ow.div_ceil(8);
        let blocks = self.desc.cout.div_ceil(4 * self.tile.cv);
        fills_subgroups(groups) && groups * blocks >= SHARED_MIN_INVOCATIONS
    }

    pub fn desc(&self) -> Conv2dDesc {
        self.desc
    }

    /// The register block chosen at creation; [`Conv2d::record`] may use smaller workgroups for
    /// small outputs ([`Tile::fitted`]) unless the layer was made with [`Conv2d::with_tile`].
    pub fn tile(&self) -> Tile {
        self.tile
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    pub fn method(&self) -> Method {
        self.method
    }

    /// A layer with zero weights (scale 1, shift 0) whose packed buffers are then written on
    /// the GPU: training re-packs its weights every step (`ops::conv2d_grad::TrainConv`) into
    /// the direct layout, which every method reads.
    pub fn zeroed(ctx: &GpuContext, desc: Conv2dDesc, activation: Activation) -> Result<Self> {
        desc.validate()?;
        let weight = vec![0.0; desc.cout * desc.cin * desc.kernel * desc.kernel];
        let params = Conv2dParams::with_bias(desc, weight, None, activation);
        let method = Method::choose(ctx, &desc);
        let tile = Tile::for_method(ctx.profile, &desc, method);
        let mut layer = Self::with_method(ctx, &params, tile, method)?;
        layer.adapt = true;
        Ok(layer)
    }

    /// The packed weights, `[cout / cob][cin][k][k][cob]` with cob = [`Conv2d::packed_block`],
    /// zero-padded in cout.
    pub fn packed_weight(&self) -> &Tensor {
        &self.weight
    }

    /// The packed epilogue: `cblocks · cob` scales, then as many shifts.
    pub fn packed_epilogue(&self) -> &Tensor {
        &self.epilogue
    }

    /// Output channels per packed block (cob).
    pub fn packed_block(&self) -> usize {
        4 * self.tile.cv
    }

    /// `inputs` are read as if concatenated along C (their channel counts must sum to cin; same N,H,W);
    /// up to 3 inputs, never materialised. `residual` (same shape as out) is added before the activation.
    pub fn output_shape(&self, inputs: &[Shape]) -> Result<Shape> {
        let d = &self.desc;
        let op = "conv2d";
        let Some(first) = inputs.first() else {
            return Err(Error::shape(op, "no input given"));
        };
        if inputs.len() > MAX_INPUTS {
            return Err(Error::shape(
                op,
                format!("{} inputs given, at most {MAX_INPUTS}", inputs.len()),
            ));
        }
        for s in inputs {
            if s.n != first.n || s.h != first.h || s.w != first.w {
                return Err(Error::shape(
                    op,
                    format!("concatenated inputs {first} and {s} differ in N, H or W"),
                ));
            }
            if s.is_empty() {
                return Err(Error::shape(op, format!("empty input {s}")));
            }
        }
        let cin: usize = inputs.iter().map(|s| s.c).sum();
        if cin != d.cin {
            let list: Vec<String> = inputs.iter().map(|s| s.to_string()).collect();
            return Err(Error::shape(
                op,
                format!(
                    "inputs {} have {cin} channels in all, the conv expects cin = {}",
                    list.join(" + "),
                    d.cin
                ),
            ));
        }
        let (oh, ow) = d.output_hw(first.h, first.w);
        if oh == 0 || ow == 0 {
            return Err(Error::shape(
                op,
                format!(
                    "input {first} is too small for a {0}×{0} kernel with padding {1}",
                    d.kernel, d.pad
                ),
            ));
        }
        Ok(Shape::new(first.n, d.cout, oh, ow))
    }

    /// The block [`Conv2d::record`] dispatches for an input of shape `input`. The Winograd
    /// block is never fitted: each workgroup size would be another 30-second pipeline compile
    /// on lavapipe.
    ///
    /// A direct layer that shares weight loads across subgroups takes fewer rows per invocation
    /// where that makes its pixel groups fill whole subgroups: the 8×8 maps of the last ResNet
    /// stage at batch 1 have 4 groups of 2 rows but 8 of one row, and sharing the weights there
    /// gains more than the shorter rows cost. Strided sharing layers take
    /// one row.
    pub fn launch_tile(&self, input: Shape) -> Tile {
        let (oh, ow) = self.desc.output_hw(input.h, input.w);
        let out = Shape::new(input.n, self.desc.cout, oh, ow);
        if !self.adapt || self.launch_method(input) != Method::Direct {
            return self.tile;
        }
        let mut tile = self.tile;
        // Strided units share no input rows, and with shared weight loads they share nothing
        // else worth having either: strided sharing layers take one row.
        let most = if self.desc.stride > 1 { 1 } else { tile.units };
        if let Some(units) = (1..=most).rev().find(|&u| self.shares_with(input, u)) {
            tile.units = units;
        }
        tile.fitted(out, self.desc.cout)
    }

    /// Whether `input` (H, W) takes the vectorised kernel: input and output widths multiples of 4.
    pub fn is_fast_path(&self, input: Shape) -> bool {
        let (_, ow) = self.desc.output_hw(input.h, input.w);
        input.w % 4 == 0 && ow % 4 == 0
    }

    /// The method [`Conv2d::record`] uses for `input`: a Winograd layer takes the direct kernels
    /// for inputs the vectorised kernels do not take. Where its 4-row × 8-column pixel groups
    /// are too few to fill whole subgroups of 8 (padding lanes would be over a fifth of the
    /// work; the 8×8 maps of the last ResNet stage at batch 1 have 2), it runs without shared
    /// weights (`OWN` in the shader: faster than the direct kernel there) if
    /// the output is at least 8 columns wide, and takes the direct kernel if not.
    ///
    /// A pointwise layer likewise takes the direct kernel where its 8-pixel groups do not fill
    /// whole subgroups, and for a concatenation of inputs ([`Conv2d::record`]).
    pub fn launch_method(&self, input: Shape) -> Method {
        let (oh, ow) = self.desc.output_hw(input.h, input.w);
        if !self.is_fast_path(input) {
            return Method::Direct;
        }
        let groups = match self.method {
            Method::Direct => return Method::Direct,
            // Maps too small to fill subgroups take the kernel without shared weights where
            // its groups are whole runs of 8 columns (the 8×8 maps at batch 1).
            Method::Winograd if ow >= 4 * WINOGRAD_TILES => return Method::Winograd,
            Method::Winograd => winograd_groups(input.n, oh, ow),
            Method::Pointwise => (input.n * oh * ow).div_ceil(8),
        };
        if fills_subgroups(groups) {
            self.method
        } else {
            Method::Direct
        }
    }

    /// Records the conv of `inputs` (read as one concatenation along C) into `out`, adding
    /// `residual` before the activation. `out` must have [`Conv2d::output_shape`] and must not be
    /// one of the inputs or the residual (the recorder refuses aliased outputs).
    pub fn record(
        &self,
        rec: &mut Recorder,
        inputs: &[&Tensor],
        residual: Option<&Tensor>,
        out: &Tensor,
    ) -> Result<()> {
        let op = "conv2d";
        let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
        let expected = self.output_shape(&shapes)?;
        if out.shape() != expected {
            return Err(Error::shape(
                op,
                format!("output is {}, expected {expected}", out.shape()),
            ));
        }
        if let Some(r) = residual {
            if r.shape() != expected {
                return Err(Error::shape(
                    op,
                    format!("residual is {}, expected {expected}", r.shape()),
                ));
            }
        }
        let d = &self.desc;
        let input = shapes[0];
        let t = &self.launch_tile(input);
        let cob = 4 * t.cv;
        let cblocks = d.cout.div_ceil(cob);
        let channels = |i: usize| shapes.get(i).map_or(0, |s| s.c as u32);
        let fast = self.is_fast_path(input);
        // Unused input slots are bound to the first input (never read).
        let x0 = inputs[0];
        let x1 = inputs.get(1).copied().unwrap_or(x0);
        let x2 = inputs.get(2).copied().unwrap_or(x0);
        let res = residual.unwrap_or(x0);
        let shift_at = (cblocks * cob / 4) as u32;
        let too_large = || Error::shape(op, format!("output {expected} is too large"));
        let access = [
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::ReadWrite,
        ];
        // The vectorised kernels' parameters for a grid of pixel groups (8 columns × t.units rows).
        let fast_params = |groups: usize, invocations: usize, row: u32| Params {
            h: input.h as u32,
            w: input.w as u32,
            oh: expected.h as u32,
            ow: expected.w as u32,
            cin: d.cin as u32,
            cout: d.cout as u32,
            n: input.n as u32,
            c0: channels(0),
            c1: channels(1),
            c2: channels(2),
            cols: expected.w.div_ceil(8) as u32,
            blocks: expected.h.div_ceil(t.units) as u32,
            groups: groups as u32,
            invocations: invocations as u32,
            row,
            shift_at,
            act: self.activation.code(),
            res: residual.is_some() as u32,
            _pad: [0; 2],
        };
        if self.launch_method(input) == Method::Winograd {
            // 4·TW columns × 4 rows per pixel group, whole subgroups of 8 per output-channel
            // block (the lanes share the weight transform).
            let tw = WINOGRAD_TILES;
            let cols = expected.w.div_ceil(4 * tw);
            let blocks = expected.h.div_ceil(4);
            let real = winograd_groups(expected.n, expected.h, expected.w);
            // Too few groups to fill subgroups: every lane transforms its own weights (OWN),
            // nothing is padded, and small workgroups spread the few invocations over the cores.
            let own = !fills_subgroups(real);
            let (groups, wg) = if own {
                (real, 8)
            } else {
                (real.next_multiple_of(8), t.wg)
            };
            let invocations = groups * cblocks;
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            let grid = grid_1d(invocations, wg);
            let params = Params {
                cols: cols as u32,
                blocks: blocks as u32,
                ..fast_params(groups, invocations, grid[0] * wg)
            };
            // Two pipelines in all (one input, or a concatenation): the epilogue is a run-time
            // parameter.
            let spec = ShaderSpec::new(WINOGRAD, "conv", &access)
                .with_constant("WG", wg)
                .with_constant("OWN", own as u32)
                .with_constant("TW", tw as u32)
                .with_constant("CAT", (inputs.len() > 1) as u32);
            let buffers = [&self.weight, &self.epilogue, x0, x1, x2, res, out];
            return rec.dispatch(&spec, &params, &buffers, grid);
        }
        let vecs = pointwise_vecs(d.cout).unwrap_or(4);
        if self.launch_method(input) == Method::Pointwise && inputs.len() == 1 {
            // Groups of 8 pixels (two quads), padded to whole subgroups of 8 per block of 4·vecs
            // output channels (the lanes share the weight loads).
            let groups = (expected.n * expected.h * expected.w)
                .div_ceil(8)
                .next_multiple_of(8);
            let invocations = groups * d.cout.div_ceil(4 * vecs);
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            // Enough workgroups for every core, as Tile::fitted does for the direct kernel.
            let mut wg = t.wg;
            while self.adapt && wg > 8 && invocations < 8 * wg as usize {
                wg /= 2;
            }
            let grid = grid_1d(invocations, wg);
            let params = fast_params(groups, invocations, grid[0] * wg);
            let spec = ShaderSpec::new(POINTWISE, "conv", &access)
                .with_constant("STRIDE", d.stride as u32)
                .with_constant("NV", vecs as u32)
                .with_constant("WG", wg);
            let buffers = [&self.weight, &self.epilogue, x0, x1, x2, res, out];
            return rec.dispatch(&spec, &params, &buffers, grid);
        }
        let (file, wg) = if fast { (SHADER, t.wg) } else { (GENERIC, 64) };
        let spec = ShaderSpec::new(file, "conv", &access)
            .with_constant("KS", d.kernel as u32)
            .with_constant("STRIDE", d.stride as u32)
            .with_constant("PAD", d.pad as u32)
            .with_constant("CV", t.cv as u32)
            .with_constant("ACT", self.activation.code())
            .with_constant("RES", residual.is_some() as u32)
            .with_constant("WG", wg);
        let buffers = [&self.weight, &self.epilogue, x0, x1, x2, res, out];
        if fast {
            let cols = expected.w.div_ceil(8);
            let blocks = expected.h.div_ceil(t.units);
            // Whole subgroups per output-channel block when they share the weight loads.
            let share = self.shares_weights(input);
            let groups = expected.n * blocks * cols;
            let groups = if share {
                groups.next_multiple_of(8)
            } else {
                groups
            };
            let invocations = groups * cblocks;
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            let grid = grid_1d(invocations, wg);
            let params = fast_params(groups, invocations, grid[0] * wg);
            let mut spec = spec
                .with_constant("U", t.units as u32)
                .with_constant("SHARE", share as u32);
            if inputs.len() > 1 {
                spec.entry = "conv_cat";
            }
            rec.dispatch(&spec, &params, &buffers, grid)
        } else {
            let pixels = expected.n * expected.h * expected.w;
            let invocations = pixels * cblocks;
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            let grid = grid_1d(invocations, wg);
            let params = GenericParams {
                h: input.h as u32,
                w: input.w as u32,
                oh: expected.h as u32,
                ow: expected.w as u32,
                cin: d.cin as u32,
                cout: d.cout as u32,
                n: input.n as u32,
                c0: channels(0),
                c1: channels(1),
                c2: channels(2),
                pixels: pixels as u32,
                invocations: invocations as u32,
                row: grid[0] * wg,
                shift_at,
                _pad: [0; 2],
            };
            rec.dispatch(&spec, &params, &buffers, grid)
        }
    }
}

/// Packs OIHW weights as [cout/cob][cin][k][k][cob] and the epilogue as scales then shifts, both
/// zero-padded to a whole number of blocks.
fn pack(params: &Conv2dParams, cob: usize) -> (Vec<f32>, Vec<f32>) {
    let d = &params.desc;
    let kk = d.kernel * d.kernel;
    let cblocks = d.cout.div_ceil(cob);
    let mut packed = vec![0.0f32; cblocks * d.cin * kk * cob];
    for co in 0..d.cout {
        let (cb, j) = (co / cob, co % cob);
        for ci in 0..d.cin {
            for t in 0..kk {
                packed[((cb * d.cin + ci) * kk + t) * cob + j] =
                    params.weight[(co * d.cin + ci) * kk + t];
            }
        }
    }
    let padded = cblocks * cob;
    let mut epi = vec![0.0f32; 2 * padded];
    epi[..d.cout].copy_from_slice(&params.scale);
    epi[padded..padded + d.cout].copy_from_slice(&params.shift);
    (packed, epi)
}

// ---------------------------------------------------------------------------------------------
// f64 CPU reference.

/// Channel c of the concatenation → (input, its channel), checking the shapes (test oracle:
/// panics on inconsistent shapes).
pub(crate) fn channel_map(
    desc: &Conv2dDesc,
    inputs: &[(&[f64], Shape)],
) -> (Shape, Vec<(usize, usize)>) {
    assert!(
        !inputs.is_empty() && inputs.len() <= MAX_INPUTS,
        "conv2d ref: 1..=3 inputs"
    );
    let first = inputs[0].1;
    let mut map = Vec::new();
    for (i, (data, s)) in inputs.iter().enumerate() {
        assert_eq!(
            (s.n, s.h, s.w),
            (first.n, first.h, first.w),
            "conv2d ref: N, H, W differ"
        );
        assert_eq!(data.len(), s.len(), "conv2d ref: input {i} length");
        map.extend((0..s.c).map(|c| (i, c)));
    }
    assert_eq!(map.len(), desc.cin, "conv2d ref: input channels");
    (first, map)
}

/// Visits every (output element, weight element, input element) triple of the conv:
/// `f(out_index, weight_index, input, input_index)`.
pub(crate) fn for_each_tap(
    desc: &Conv2dDesc,
    first: Shape,
    map: &[(usize, usize)],
    inputs: &[(&[f64], Shape)],
    mut f: impl FnMut(usize, usize, usize, usize),
) {
    let (oh, ow) = desc.output_hw(first.h, first.w);
    let k = desc.kernel;
    for n in 0..first.n {
        for co in 0..desc.cout {
            for oy in 0..oh {
                for ox in 0..ow {
                    let o = ((n * desc.cout + co) * oh + oy) * ow + ox;
                    for (ci, &(i, c)) in map.iter().enumerate() {
                        let s = inputs[i].1;
                        for ky in 0..k {
                            let iy = (oy * desc.stride + ky) as isize - desc.pad as isize;
                            if iy < 0 || iy >= first.h as isize {
                                continue;
                            }
                            for kx in 0..k {
                                let ix = (ox * desc.stride + kx) as isize - desc.pad as isize;
                                if ix < 0 || ix >= first.w as isize {
                                    continue;
                                }
                                let wi = ((co * desc.cin + ci) * k + ky) * k + kx;
                                let xi =
                                    ((n * s.c + c) * first.h + iy as usize) * first.w + ix as usize;
                                f(o, wi, i, xi);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The pre-activation conv output `conv(concat(inputs)) + bias` in f64, NCHW.
///
/// Panics on inconsistent shapes (a test oracle); [`Conv2d::output_shape`] and
/// `conv2d_grad::TrainConv` return the errors.
pub fn conv2d_ref(
    desc: Conv2dDesc,
    inputs: &[(&[f64], Shape)],
    weight: &[f64],
    bias: Option<&[f64]>,
) -> Vec<f64> {
    let (first, map) = channel_map(&desc, inputs);
    assert_eq!(
        weight.len(),
        desc.cout * desc.cin * desc.kernel * desc.kernel
    );
    let (oh, ow) = desc.output_hw(first.h, first.w);
    let plane = oh * ow;
    let mut out = vec![0.0f64; first.n * desc.cout * plane];
    if let Some(b) = bias {
        assert_eq!(b.len(), desc.cout);
        for (i, v) in out.iter_mut().enumerate() {
            *v = b[(i / plane) % desc.cout];
        }
    }
    for_each_tap(&desc, first, &map, inputs, |o, wi, i, xi| {
        out[o] += weight[wi] * inputs[i].0[xi];
    });
    out
}
