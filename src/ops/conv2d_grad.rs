//! Conv training: a conv whose OIHW weights live on the GPU ([`TrainConv`]), its forward through
//! the inference kernel, and the two backward passes, plus f64 CPU references and the gradient
//! checks.
//!
//! - **Forward**: `shaders/conv2d.wgsl` (register-blocked, fused bias and activation) reading
//!   weights packed by [`TrainConv::record_pack`] on the GPU, once per optimiser step.
//! - **Input gradient**: the same forward kernel on the flipped, transposed weights (packed in
//!   the same dispatch list): a stride-1 conv with padding `k − 1 − pad` of `dL/dy`. For stride 2,
//!   `dL/dy` is first spread over a zero-inserted grid (`dilate`), which turns the transposed
//!   conv into a stride-1 one at the cost of multiplying zeros. The result goes straight into the
//!   input's gradient when there is one input and nothing to accumulate; otherwise into a scratch
//!   tensor that `split` adds or copies into each concatenated input's gradient.
//! - **Weight gradient**: `shaders/conv2d_grad.wgsl`, a long reduction over `N·OH·OW` per weight
//!   element. One invocation keeps `CO` output channels × `CI` input channels × one kernel row of
//!   taps in vec4 registers; the rows `N·OH` are split into chunks for parallelism and the chunks
//!   summed in a fixed order afterwards, so results are bit-identical run to run (no atomics).
//!   Widths that are not multiples of 4 take a simple scalar kernel. On lavapipe, 3×3 stride-1
//!   layers take `dw3w`, the same block in the Winograd domain (F(2×2, 3×3)): fewer updates of
//!   the spilled accumulators.
//!
//! The backward passes take the gradient w.r.t. the **pre-activation** output; the activation's
//! own backward is a separate op.

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, KernelProfile, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::conv2d::{channel_map, conv2d_ref, for_each_tap, Activation, Conv2d, Conv2dDesc};
use crate::ops::conv2d_tuning::{fills_subgroups, WINOGRAD_SUBGROUP};

const SHADER: &str = "conv2d_grad.wgsl";
const UTIL: &str = "conv2d_grad_util.wgsl";
const UTIL_WG: u32 = 64;
const OP: &str = "conv2d_grad";

crate::uniform_struct! {
    struct PackParams {
        len: u32,
        row: u32,
        cout: u32,
        cin: u32,
        kk: u32,
        cob: u32,
        transpose: u32,
        _pad: u32,
    }
}

crate::uniform_struct! {
    struct BiasParams {
        len: u32,
        row: u32,
        at: u32,
        _pad: u32,
    }
}

crate::uniform_struct! {
    struct DilateParams {
        len: u32,
        row: u32,
        oh: u32,
        ow: u32,
        zh: u32,
        zw: u32,
        stride: u32,
        accumulate: u32,
    }
}

crate::uniform_struct! {
    struct SplitParams {
        len: u32,
        row: u32,
        plane: u32,
        c_src: u32,
        c_out: u32,
        off: u32,
        accumulate: u32,
        _pad: u32,
    }
}

crate::uniform_struct! {
    struct RedParams {
        h: u32,
        w: u32,
        oh: u32,
        ow: u32,
        cin: u32,
        cout: u32,
        c0: u32,
        c1: u32,
        c2: u32,
        rows: u32,
        rpc: u32,
        chunks: u32,
        total: u32,
        invocations: u32,
        row: u32,
        _pad: u32,
    }
}

crate::uniform_struct! {
    struct DwParams {
        h: u32,
        w: u32,
        oh: u32,
        ow: u32,
        cin: u32,
        cout: u32,
        c0: u32,
        c1: u32,
        c2: u32,
        rows: u32,
        rpc: u32,
        chunks: u32,
        cols: u32,
        cob_blocks: u32,
        cib_blocks: u32,
        total: u32,
        invocations: u32,
        row: u32,
        _pad: [u32; 2],
    }
}

/// The register block of the weight-gradient kernel: `co` output channels × `ci` input
/// channels × one kernel row, and the invocations to aim for (chunks of rows are added until
/// there are that many). `share`: the lanes of each subgroup share their dy loads (`SHARE` in
/// conv2d_grad.wgsl), where the adapter has subgroups of 8. `winograd`: 3×3 stride-1 layers
/// ([`WeightTile::all_rows`]) take `dw3w`, the same block's gradient in the Winograd domain
/// (F(2×2, 3×3)), instead of `dw3` (ignored for other layers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WeightTile {
    pub co: usize,
    pub ci: usize,
    pub wg: u32,
    pub target: usize,
    pub share: bool,
    pub winograd: bool,
}

impl WeightTile {
    /// Whether `desc` takes the kernel that keeps all 9 taps (3×3, stride 1, padding 1).
    pub fn all_rows(desc: &Conv2dDesc) -> bool {
        desc.kernel == 3 && desc.stride == 1 && desc.pad == 1
    }

    pub fn choose(profile: KernelProfile, desc: &Conv2dDesc) -> Self {
        let mut tile = Self::block(profile, desc);
        // Sharing pads the input-channel blocks to whole subgroups: worth it where few lanes
        // are padding (lavapipe, whose storage loads are loops over the lanes).
        tile.share = profile == KernelProfile::Cpu && fills_subgroups(desc.cin.div_ceil(tile.ci));
        // dw3w measured faster than dw3 on lavapipe (docs/performance.md, "Training step").
        tile.winograd = profile == KernelProfile::Cpu && Self::all_rows(desc);
        tile
    }

    fn block(profile: KernelProfile, desc: &Conv2dDesc) -> Self {
        let k = desc.kernel;
        match profile {
            // All 9 taps: 8 × 4 channels × 9 taps = 288 vec4 accumulators, faster than 8 × 2 on
            // the `small` training step.
            KernelProfile::Cpu if Self::all_rows(desc) => Self {
                co: desc.cout.min(8),
                ci: desc.cin.min(4),
                wg: 32,
                target: 512,
                share: false,
                winograd: false,
            },
            // lavapipe: 8 × 4 channels (8 × 3 from 7×7 on: the stem and SRNet's 9×9 read 3
            // channels), 96..216 vec4 accumulators, the best among 8×{1,2,3,4} and 4×4;
            // a few hundred invocations (16+ workgroups) for two or more cores.
            KernelProfile::Cpu => Self {
                co: desc.cout.min(8),
                ci: (if k >= 7 { 3 } else { 4 }).min(desc.cin),
                wg: 32,
                target: 512,
                share: false,
                winograd: false,
            },
            KernelProfile::Gpu => Self {
                co: desc.cout.min(4),
                ci: 1,
                wg: 64,
                target: 1 << 16,
                share: false,
                winograd: false,
            },
        }
    }
}

/// Chunks of `rows` rows for `base` invocations per chunk so that there are about `target`.
fn chunking(base: usize, rows: usize, target: usize) -> (usize, usize) {
    let chunks = target.div_ceil(base.max(1)).clamp(1, rows.max(1));
    let rpc = rows.div_ceil(chunks);
    (rows.div_ceil(rpc), rpc)
}

/// A conv whose weights live on the GPU and change every optimiser step.
pub struct TrainConv {
    pub desc: Conv2dDesc,
    /// OIHW `[cout, cin, k, k]`.
    pub weight: Tensor,
    /// `[1, cout, 1, 1]`.
    pub bias: Option<Tensor>,
    activation: Activation,
    /// The forward kernel with its packed weights (re-packed by `record_pack`).
    forward: Conv2d,
    /// The stride-1 conv of (zero-inserted) dL/dy that gives dL/dx: cout → cin channels,
    /// padding k − 1 − pad, weights flipped and transposed.
    transposed: Conv2d,
    /// The weight-gradient block, when not [`WeightTile::choose`]'s (benchmarks).
    weight_tile: Option<WeightTile>,
}

impl TrainConv {
    pub fn new(
        ctx: &GpuContext,
        desc: Conv2dDesc,
        weight: &[f32],
        bias: Option<&[f32]>,
        activation: Activation,
    ) -> Result<Self> {
        let forward = Conv2d::zeroed(ctx, desc, activation)?;
        let k = desc.kernel;
        let wshape = Shape::new(desc.cout, desc.cin, k, k);
        if weight.len() != wshape.len() {
            return Err(Error::InvalidArgument(format!(
                "{OP} {desc:?}: weight has {} values, expected {} = {wshape} (OIHW)",
                weight.len(),
                wshape.len()
            )));
        }
        if let Some(b) = bias {
            if b.len() != desc.cout {
                return Err(Error::InvalidArgument(format!(
                    "{OP} {desc:?}: bias has {} values, expected cout = {}",
                    b.len(),
                    desc.cout
                )));
            }
        }
        let tdesc = Conv2dDesc {
            cin: desc.cout,
            cout: desc.cin,
            kernel: k,
            stride: 1,
            pad: k - 1 - desc.pad,
        };
        let transposed = Conv2d::zeroed(ctx, tdesc, Activation::None)?;
        let weight = Tensor::from_data(ctx, wshape, weight, "train conv weight")?;
        let bias = match bias {
            Some(b) => Some(Tensor::from_data(
                ctx,
                Shape::new(1, desc.cout, 1, 1),
                b,
                "train conv bias",
            )?),
            None => None,
        };
        let layer = Self {
            desc,
            weight,
            bias,
            activation,
            forward,
            transposed,
            weight_tile: None,
        };
        let mut rec = Recorder::new(ctx);
        layer.record_pack(&mut rec)?;
        rec.run()?;
        Ok(layer)
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The forward layer (its method and blocks; its weights are re-packed by `record_pack`).
    pub fn forward_conv(&self) -> &Conv2d {
        &self.forward
    }

    /// The stride-1 conv of dL/dy that gives dL/dx (flipped, transposed weights).
    pub fn input_grad_conv(&self) -> &Conv2d {
        &self.transposed
    }

    /// Uses `tile` for the weight gradient instead of [`WeightTile::choose`]'s (benchmarks).
    pub fn with_weight_tile(mut self, tile: WeightTile) -> Result<Self> {
        if !(1..=8).contains(&tile.co)
            || !(1..=4).contains(&tile.ci)
            || tile.wg == 0
            || tile.wg > 256
            || (tile.share && tile.wg % WINOGRAD_SUBGROUP != 0)
        {
            return Err(Error::InvalidArgument(format!(
                "{OP}: invalid weight tile {tile:?}"
            )));
        }
        self.weight_tile = Some(tile);
        Ok(self)
    }

    /// The output shape for `inputs` read as one concatenation along C (see [`Conv2d::output_shape`]).
    pub fn output_shape(&self, inputs: &[Shape]) -> Result<Shape> {
        self.forward.output_shape(inputs)
    }

    /// Re-packs `weight` (+ bias) into the layouts the forward and input-gradient kernels read.
    /// Record once per step, after the optimiser has updated `weight`.
    pub fn record_pack(&self, rec: &mut Recorder) -> Result<()> {
        let d = &self.desc;
        let kk = (d.kernel * d.kernel) as u32;
        for (layer, transpose) in [(&self.forward, false), (&self.transposed, true)] {
            let packed = layer.packed_weight();
            // One invocation per 4 consecutive values.
            let len = packed.shape().len() / 4;
            let grid = grid_1d(len, UTIL_WG);
            let (cout, cin) = if transpose {
                (d.cin, d.cout)
            } else {
                (d.cout, d.cin)
            };
            let params = PackParams {
                len: len as u32,
                row: grid[0] * UTIL_WG,
                cout: cout as u32,
                cin: cin as u32,
                kk,
                cob: layer.packed_block() as u32,
                transpose: transpose as u32,
                _pad: 0,
            };
            let spec = ShaderSpec::new(UTIL, "pack", &[Access::Read, Access::ReadWrite])
                .with_constant("WG", UTIL_WG);
            rec.dispatch(&spec, &params, &[&self.weight, packed], grid)?;
        }
        if let Some(bias) = &self.bias {
            let epi = self.forward.packed_epilogue();
            let grid = grid_1d(d.cout, UTIL_WG);
            let params = BiasParams {
                len: d.cout as u32,
                row: grid[0] * UTIL_WG,
                at: (epi.shape().len() / 2) as u32,
                _pad: 0,
            };
            let spec = ShaderSpec::new(UTIL, "bias_shift", &[Access::Read, Access::ReadWrite])
                .with_constant("WG", UTIL_WG);
            rec.dispatch(&spec, &params, &[bias, epi], grid)?;
        }
        Ok(())
    }

    /// y = act(conv(concat(inputs)) + bias). Up to 3 inputs read as if concatenated along C.
    pub fn record_forward(
        &self,
        rec: &mut Recorder,
        inputs: &[&Tensor],
        out: &Tensor,
    ) -> Result<()> {
        self.forward.record(rec, inputs, None, out)
    }

    /// Checks the shapes of a backward call: the inputs' shapes give the output's, which
    /// `grad_out` must have.
    fn check_grad_out(&self, inputs: &[Shape], grad_out: &Tensor, what: &str) -> Result<Shape> {
        let expected = self.output_shape(inputs)?;
        if grad_out.shape() != expected {
            let list: Vec<String> = inputs.iter().map(|s| s.to_string()).collect();
            return Err(Error::shape(
                OP,
                format!(
                    "{what}: grad_out is {}, expected {expected} for inputs {} ({:?})",
                    grad_out.shape(),
                    list.join(" + "),
                    self.desc
                ),
            ));
        }
        Ok(expected)
    }

    /// dL/d(input_i) for each concatenated input (split along C), from dL/d(pre-activation
    /// output). `accumulate`: add to what the gradients hold instead of overwriting them.
    pub fn record_backward_input(
        &self,
        rec: &mut Recorder,
        grad_out: &Tensor,
        grad_inputs: &[&Tensor],
        accumulate: bool,
    ) -> Result<()> {
        let shapes: Vec<Shape> = grad_inputs.iter().map(|t| t.shape()).collect();
        let out = self.check_grad_out(&shapes, grad_out, "backward_input")?;
        let d = &self.desc;
        let ctx = rec.ctx();
        let first = shapes[0];
        let spread = |rec: &mut Recorder, src: &Tensor, dst: &Tensor, accumulate: bool| {
            let (s, z) = (src.shape(), dst.shape());
            // By vec4s of z where its rows allow (strides are 1 or 2, so only 2 comes here).
            let lanes = if d.stride == 2 && z.w % 4 == 0 { 4 } else { 1 };
            let len = z.len() / lanes;
            let grid = grid_1d(len, UTIL_WG);
            let params = DilateParams {
                len: len as u32,
                row: grid[0] * UTIL_WG,
                oh: s.h as u32,
                ow: s.w as u32,
                zh: z.h as u32,
                zw: z.w as u32,
                stride: d.stride as u32,
                accumulate: accumulate as u32,
            };
            let entry = if lanes == 4 { "dilate4" } else { "dilate" };
            let spec = ShaderSpec::new(UTIL, entry, &[Access::Read, Access::ReadWrite])
                .with_constant("WG", UTIL_WG);
            rec.dispatch(&spec, &params, &[src, dst], grid)
        };
        // A strided 1×1 conv reads only the pixels (s·y, s·x): its input gradient is the 1×1
        // transposed conv of dL/dy at the output's size, spread onto those pixels (zeros, or
        // nothing added, elsewhere): a quarter of the work of the zero-inserted form below.
        if d.kernel == 1 && d.pad == 0 && d.stride > 1 && grad_inputs.len() == 1 {
            let small = Tensor::empty(
                ctx,
                Shape::new(out.n, d.cin, out.h, out.w),
                "conv grad input (strided 1x1)",
            )?;
            self.transposed.record(rec, &[grad_out], None, &small)?;
            return spread(rec, &small, grad_inputs[0], accumulate);
        }
        // The (zero-inserted) gradient the transposed conv reads.
        let src = if d.stride == 1 {
            grad_out.clone()
        } else {
            let zh = first.h + 2 * d.pad + 1 - d.kernel;
            let zw = first.w + 2 * d.pad + 1 - d.kernel;
            let z = Tensor::empty(ctx, Shape::new(out.n, out.c, zh, zw), "conv grad dilated")?;
            spread(rec, grad_out, &z, false)?;
            z
        };
        if grad_inputs.len() == 1 && !accumulate {
            return self.transposed.record(rec, &[&src], None, grad_inputs[0]);
        }
        let full = Tensor::empty(
            ctx,
            Shape::new(first.n, d.cin, first.h, first.w),
            "conv grad input scratch",
        )?;
        self.transposed.record(rec, &[&src], None, &full)?;
        let mut off = 0;
        for g in grad_inputs {
            let s = g.shape();
            // By vec4s where the planes allow.
            let lanes = if s.plane() % 4 == 0 { 4 } else { 1 };
            let len = s.len() / lanes;
            let grid = grid_1d(len, UTIL_WG);
            let params = SplitParams {
                len: len as u32,
                row: grid[0] * UTIL_WG,
                plane: (s.plane() / lanes) as u32,
                c_src: d.cin as u32,
                c_out: s.c as u32,
                off: off as u32,
                accumulate: accumulate as u32,
                _pad: 0,
            };
            let spec = ShaderSpec::new(UTIL, "split", &[Access::Read, Access::ReadWrite])
                .with_constant("WG", UTIL_WG)
                .with_constant("V4", (lanes == 4) as u32);
            rec.dispatch(&spec, &params, &[&full, *g], grid)?;
            off += s.c;
        }
        Ok(())
    }

    /// dL/dW (overwritten, OIHW) and dL/dbias (overwritten, when the conv has a bias and
    /// `grad_bias` is given), from the forward's inputs and dL/d(pre-activation output).
    pub fn record_backward_weight(
        &self,
        rec: &mut Recorder,
        inputs: &[&Tensor],
        grad_out: &Tensor,
        grad_weight: &Tensor,
        grad_bias: Option<&Tensor>,
    ) -> Result<()> {
        let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
        let out = self.check_grad_out(&shapes, grad_out, "backward_weight")?;
        let d = &self.desc;
        let k = d.kernel;
        let total = d.cout * d.cin * k * k;
        if grad_weight.shape().len() != total {
            return Err(Error::shape(
                OP,
                format!(
                    "grad_weight is {}, expected {} values = {}",
                    grad_weight.shape(),
                    total,
                    self.weight.shape()
                ),
            ));
        }
        if let Some(gb) = grad_bias {
            if self.bias.is_none() {
                return Err(Error::InvalidArgument(format!(
                    "{OP} {d:?}: grad_bias given for a conv without bias"
                )));
            }
            if gb.shape().len() != d.cout {
                return Err(Error::shape(
                    OP,
                    format!("grad_bias is {}, expected {} values", gb.shape(), d.cout),
                ));
            }
        }
        let ctx = rec.ctx();
        let first = shapes[0];
        let channels = |i: usize| shapes.get(i).map_or(0, |s| s.c as u32);
        let rows = out.n * out.h;
        let x0 = inputs[0];
        let x1 = inputs.get(1).copied().unwrap_or(x0);
        let x2 = inputs.get(2).copied().unwrap_or(x0);
        let fast = first.w % 4 == 0 && out.w % 4 == 0;
        let red = RedParams {
            h: first.h as u32,
            w: first.w as u32,
            oh: out.h as u32,
            ow: out.w as u32,
            cin: d.cin as u32,
            cout: d.cout as u32,
            c0: channels(0),
            c1: channels(1),
            c2: channels(2),
            rows: rows as u32,
            rpc: 0,
            chunks: 0,
            total: total as u32,
            invocations: 0,
            row: 0,
            _pad: 0,
        };
        let too_large = || Error::shape(OP, format!("output {out} is too large"));
        // The weight gradient, into `grad_weight` directly or per chunk into a scratch buffer.
        let partial_for = |chunks: usize, len: usize, into: &Tensor| -> Result<Tensor> {
            if chunks == 1 {
                Ok(into.clone())
            } else {
                Tensor::empty(ctx, Shape::flat(chunks * len), "conv grad partial sums")
            }
        };
        let chunks = if fast {
            let t = self
                .weight_tile
                .unwrap_or_else(|| WeightTile::choose(ctx.profile, d));
            let all_rows = WeightTile::all_rows(d);
            // dw3w: chunks of tile rows (pairs of output rows), so that no chunk splits a tile.
            let wino = all_rows && t.winograd;
            let rows = if wino {
                out.n * out.h.div_ceil(2)
            } else {
                rows
            };
            let share = t.share && ctx.subgroup_size() == Some(WINOGRAD_SUBGROUP);
            let cob_blocks = d.cout.div_ceil(t.co);
            let mut cib_blocks = d.cin.div_ceil(t.ci);
            if share {
                cib_blocks = cib_blocks.next_multiple_of(WINOGRAD_SUBGROUP as usize);
            }
            // Runs of 8 output pixels, or 4 where a run of 8 would be half empty.
            let run = if out.w <= 4 { 4 } else { 8 };
            let base = cob_blocks * cib_blocks * if all_rows { 1 } else { k };
            let (chunks, rpc) = chunking(base, rows, t.target);
            let invocations = base * chunks;
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            let grid = grid_1d(invocations, t.wg);
            let params = DwParams {
                h: red.h,
                w: red.w,
                oh: red.oh,
                ow: red.ow,
                cin: red.cin,
                cout: red.cout,
                c0: red.c0,
                c1: red.c1,
                c2: red.c2,
                rows: rows as u32,
                rpc: rpc as u32,
                chunks: chunks as u32,
                cols: out.w.div_ceil(run) as u32,
                cob_blocks: cob_blocks as u32,
                cib_blocks: cib_blocks as u32,
                total: total as u32,
                invocations: invocations as u32,
                row: grid[0] * t.wg,
                _pad: [0; 2],
            };
            let spec = ShaderSpec::new(
                SHADER,
                match (all_rows, wino) {
                    (true, true) => "dw3w",
                    (true, false) => "dw3",
                    _ => "dw",
                },
                &[
                    Access::Read,
                    Access::Read,
                    Access::Read,
                    Access::Read,
                    Access::ReadWrite,
                ],
            )
            .with_constant("KS", k as u32)
            .with_constant("STRIDE", d.stride as u32)
            .with_constant("PAD", d.pad as u32)
            .with_constant("CO", t.co as u32)
            .with_constant("CI", t.ci as u32)
            .with_constant("WG", t.wg)
            .with_constant("CAT", (inputs.len() > 1) as u32)
            .with_constant("ALL_ROWS", all_rows as u32)
            .with_constant("SHARE", share as u32)
            .with_constant("RUN", run as u32);
            let dst = partial_for(chunks, total, grad_weight)?;
            rec.dispatch(&spec, &params, &[x0, x1, x2, grad_out, &dst], grid)?;
            (chunks, dst)
        } else {
            let target = match ctx.profile {
                KernelProfile::Cpu => 4096,
                KernelProfile::Gpu => 1 << 16,
            };
            let (chunks, rpc) = chunking(total, rows, target);
            let invocations = total * chunks;
            if invocations > u32::MAX as usize / 2 {
                return Err(too_large());
            }
            let grid = grid_1d(invocations, UTIL_WG);
            let params = RedParams {
                rpc: rpc as u32,
                chunks: chunks as u32,
                invocations: invocations as u32,
                row: grid[0] * UTIL_WG,
                ..red
            };
            let spec = ShaderSpec::new(
                UTIL,
                "dw_generic",
                &[
                    Access::Read,
                    Access::Read,
                    Access::Read,
                    Access::Read,
                    Access::ReadWrite,
                ],
            )
            .with_constant("KS", k as u32)
            .with_constant("STRIDE", d.stride as u32)
            .with_constant("PAD", d.pad as u32)
            .with_constant("WG", UTIL_WG);
            let dst = partial_for(chunks, total, grad_weight)?;
            rec.dispatch(&spec, &params, &[x0, x1, x2, grad_out, &dst], grid)?;
            (chunks, dst)
        };
        let reduce =
            |rec: &mut Recorder, chunks: usize, len: usize, partial: &Tensor, into: &Tensor| {
                let grid = grid_1d(len, UTIL_WG);
                let params = RedParams {
                    chunks: chunks as u32,
                    total: len as u32,
                    row: grid[0] * UTIL_WG,
                    ..red
                };
                let spec = ShaderSpec::new(UTIL, "reduce", &[Access::Read, Access::ReadWrite])
                    .with_constant("WG", UTIL_WG);
                rec.dispatch(&spec, &params, &[partial, into], grid)
            };
        if chunks.0 > 1 {
            reduce(rec, chunks.0, total, &chunks.1, grad_weight)?;
        }
        if let Some(gb) = grad_bias {
            let target = match ctx.profile {
                KernelProfile::Cpu => 256,
                KernelProfile::Gpu => 1 << 14,
            };
            let (chunks, rpc) = chunking(d.cout, rows, target);
            let invocations = d.cout * chunks;
            let grid = grid_1d(invocations, UTIL_WG);
            let params = RedParams {
                rpc: rpc as u32,
                chunks: chunks as u32,
                invocations: invocations as u32,
                row: grid[0] * UTIL_WG,
                ..red
            };
            let spec = ShaderSpec::new(UTIL, "db", &[Access::Read, Access::ReadWrite])
                .with_constant("WG", UTIL_WG);
            let dst = partial_for(chunks, d.cout, gb)?;
            rec.dispatch(&spec, &params, &[grad_out, &dst], grid)?;
            if chunks > 1 {
                reduce(rec, chunks, d.cout, &dst, gb)?;
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// f64 CPU references.

/// The backward of [`conv2d_ref`] for `grad_out` = dL/d(pre-activation output):
/// (dL/d(input_i) for each input, dL/dW (OIHW), dL/dbias).
pub fn conv2d_backward_ref(
    desc: Conv2dDesc,
    inputs: &[(&[f64], Shape)],
    weight: &[f64],
    grad_out: &[f64],
) -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
    let (first, map) = channel_map(&desc, inputs);
    let (oh, ow) = desc.output_hw(first.h, first.w);
    let plane = oh * ow;
    assert_eq!(
        grad_out.len(),
        first.n * desc.cout * plane,
        "conv2d ref: grad_out length"
    );
    assert_eq!(
        weight.len(),
        desc.cout * desc.cin * desc.kernel * desc.kernel
    );
    let mut dx: Vec<Vec<f64>> = inputs.iter().map(|(d, _)| vec![0.0; d.len()]).collect();
    let mut dw = vec![0.0f64; weight.len()];
    let mut db = vec![0.0f64; desc.cout];
    for (i, g) in grad_out.iter().enumerate() {
        db[(i / plane) % desc.cout] += g;
    }
    for_each_tap(&desc, first, &map, inputs, |o, wi, i, xi| {
        let g = grad_out[o];
        dw[wi] += g * inputs[i].0[xi];
        dx[i][xi] += g * weight[wi];
    });
    (dx, dw, db)
}

// ---------------------------------------------------------------------------------------------
// Gradient checks.

/// One conv variant of the network, checked by [`gradcheck`].
struct Variant {
    name: &'static str,
    cout: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    split: &'static [usize],
    bias: bool,
}

const VARIANTS: &[Variant] = &[
    Variant {
        name: "stem k7 s2",
        cout: 4,
        kernel: 7,
        stride: 2,
        pad: 3,
        split: &[3],
        bias: false,
    },
    Variant {
        name: "k3 s1",
        cout: 6,
        kernel: 3,
        stride: 1,
        pad: 1,
        split: &[5],
        bias: true,
    },
    Variant {
        name: "k3 s2",
        cout: 6,
        kernel: 3,
        stride: 2,
        pad: 1,
        split: &[5],
        bias: false,
    },
    Variant {
        name: "k1 s1",
        cout: 6,
        kernel: 1,
        stride: 1,
        pad: 0,
        split: &[5],
        bias: false,
    },
    Variant {
        name: "k1 s2 (downsample)",
        cout: 6,
        kernel: 1,
        stride: 2,
        pad: 0,
        split: &[5],
        bias: false,
    },
    Variant {
        name: "srnet k9 p4",
        cout: 4,
        kernel: 9,
        stride: 1,
        pad: 4,
        split: &[3],
        bias: true,
    },
    Variant {
        name: "srnet k5 p2",
        cout: 3,
        kernel: 5,
        stride: 1,
        pad: 2,
        split: &[5],
        bias: true,
    },
    Variant {
        name: "head k3 -> 3",
        cout: 3,
        kernel: 3,
        stride: 1,
        pad: 1,
        split: &[6],
        bias: true,
    },
    Variant {
        name: "fuse k3 concat 5+4+3",
        cout: 6,
        kernel: 3,
        stride: 1,
        pad: 1,
        split: &[5, 4, 3],
        bias: false,
    },
];

fn random_vec(len: usize, rng: &mut Rng) -> Vec<f64> {
    (0..len).map(|_| rng.uniform(-1.0, 1.0) as f64).collect()
}

fn shapes_text(split: &[usize], n: usize, hw: usize) -> String {
    let list: Vec<String> = split.iter().map(|c| c.to_string()).collect();
    format!("[{n}, {}, {hw}, {hw}]", list.join("+"))
}

/// CPU backward vs finite differences, for every input, the weight and the bias.
fn cpu_rows(v: &Variant, desc: Conv2dDesc, rows: &mut Vec<GradCheckRow>, rng: &mut Rng) {
    let (n, hw) = (if v.kernel >= 7 { 1 } else { 2 }, 7);
    let shapes: Vec<Shape> = v.split.iter().map(|&c| Shape::new(n, c, hw, hw)).collect();
    let xs: Vec<Vec<f64>> = shapes.iter().map(|s| random_vec(s.len(), rng)).collect();
    let k = desc.kernel;
    let weight = random_vec(desc.cout * desc.cin * k * k, rng);
    let bias = random_vec(desc.cout, rng);
    let bias_opt = v.bias.then_some(bias.as_slice());
    let (oh, ow) = desc.output_hw(hw, hw);
    let proj = random_vec(n * desc.cout * oh * ow, rng);
    let inputs = |xs: &[Vec<f64>]| -> Vec<(Vec<f64>, Shape)> {
        xs.iter().cloned().zip(shapes.iter().copied()).collect()
    };
    let loss = |xs: &[Vec<f64>], w: &[f64], b: Option<&[f64]>| {
        let owned = inputs(xs);
        let refs: Vec<(&[f64], Shape)> = owned.iter().map(|(d, s)| (d.as_slice(), *s)).collect();
        dot(&proj, &conv2d_ref(desc, &refs, w, b))
    };
    let owned = inputs(&xs);
    let refs: Vec<(&[f64], Shape)> = owned.iter().map(|(d, s)| (d.as_slice(), *s)).collect();
    let (dx, dw, db) = conv2d_backward_ref(desc, &refs, &weight, &proj);
    let h = 1e-4;
    let shape = shapes_text(v.split, n, hw);
    for (i, x) in xs.iter().enumerate() {
        let numeric = finite_differences(
            |xi| {
                let mut all = xs.clone();
                all[i] = xi.to_vec();
                loss(&all, &weight, bias_opt)
            },
            x,
            h,
        );
        rows.push(GradCheckRow::cpu(
            format!("conv2d {} / d_input{i}", v.name),
            shape.clone(),
            &dx[i],
            &numeric,
        ));
    }
    let numeric = finite_differences(|w| loss(&xs, w, bias_opt), &weight, h);
    rows.push(GradCheckRow::cpu(
        format!("conv2d {} / d_weight", v.name),
        shape.clone(),
        &dw,
        &numeric,
    ));
    if v.bias {
        let numeric = finite_differences(|b| loss(&xs, &weight, Some(b)), &bias, h);
        rows.push(GradCheckRow::cpu(
            format!("conv2d {} / d_bias", v.name),
            shape,
            &db,
            &numeric,
        ));
    }
}

/// Values rounded to f32, as the GPU sees them, in f64.
fn rounded(len: usize, rng: &mut Rng) -> (Vec<f32>, Vec<f64>) {
    let f: Vec<f32> = (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let d = f.iter().map(|&v| v as f64).collect();
    (f, d)
}

/// GPU forward and backward (both gradients) vs the f64 CPU references at batch `n`, `hw × hw`.
/// `winograd`: forces the 3×3 weight-gradient kernel (dw3w or dw3), named in the rows.
#[allow(clippy::too_many_arguments)]
fn gpu_rows(
    ctx: &GpuContext,
    v: &Variant,
    desc: Conv2dDesc,
    n: usize,
    hw: usize,
    winograd: Option<bool>,
    rows: &mut Vec<GradCheckRow>,
    rng: &mut Rng,
) -> Result<()> {
    let k = desc.kernel;
    let shapes: Vec<Shape> = v.split.iter().map(|&c| Shape::new(n, c, hw, hw)).collect();
    let xs: Vec<(Vec<f32>, Vec<f64>)> = shapes.iter().map(|s| rounded(s.len(), rng)).collect();
    let (w32, w64) = rounded(desc.cout * desc.cin * k * k, rng);
    let (b32, b64) = rounded(desc.cout, rng);
    let layer = TrainConv::new(
        ctx,
        desc,
        &w32,
        v.bias.then_some(b32.as_slice()),
        Activation::None,
    )?;
    let layer = match winograd {
        Some(winograd) => layer.with_weight_tile(WeightTile {
            winograd,
            ..WeightTile::choose(ctx.profile, &desc)
        })?,
        None => layer,
    };
    let inputs: Vec<Tensor> = xs
        .iter()
        .zip(&shapes)
        .map(|((x, _), s)| Tensor::from_data(ctx, *s, x, "gradcheck input"))
        .collect::<Result<_>>()?;
    let out_shape = layer.output_shape(&shapes)?;
    let (g32, g64) = rounded(out_shape.len(), rng);
    let grad_out = Tensor::from_data(ctx, out_shape, &g32, "gradcheck grad_out")?;
    let nan = |s: Shape| Tensor::filled(ctx, s, f32::NAN, "gradcheck output");
    let y = nan(out_shape)?;
    let dxs: Vec<Tensor> = shapes.iter().map(|&s| nan(s)).collect::<Result<_>>()?;
    let dw = nan(layer.weight.shape())?;
    let db = nan(Shape::new(1, desc.cout, 1, 1))?;
    let mut rec = Recorder::new(ctx);
    let xr: Vec<&Tensor> = inputs.iter().collect();
    let dxr: Vec<&Tensor> = dxs.iter().collect();
    layer.record_forward(&mut rec, &xr, &y)?;
    layer.record_backward_input(&mut rec, &grad_out, &dxr, false)?;
    layer.record_backward_weight(&mut rec, &xr, &grad_out, &dw, v.bias.then_some(&db))?;
    rec.run()?;

    let refs: Vec<(&[f64], Shape)> = xs
        .iter()
        .zip(&shapes)
        .map(|((_, d), s)| (d.as_slice(), *s))
        .collect();
    let bias = v.bias.then_some(b64.as_slice());
    let want_y = conv2d_ref(desc, &refs, &w64, bias);
    let (want_dx, want_dw, want_db) = conv2d_backward_ref(desc, &refs, &w64, &g64);
    let shape = shapes_text(v.split, n, hw);
    let kernel = match winograd {
        Some(true) => " (dW dw3w)",
        Some(false) => " (dW dw3)",
        None => "",
    };
    let name = |what: &str| format!("conv2d {}{kernel} / {what}", v.name);
    rows.push(GradCheckRow::gpu(
        name("forward"),
        shape.clone(),
        &y.download(ctx)?,
        &want_y,
    ));
    for (i, t) in dxs.iter().enumerate() {
        rows.push(GradCheckRow::gpu(
            name(&format!("d_input{i}")),
            shape.clone(),
            &t.download(ctx)?,
            &want_dx[i],
        ));
    }
    rows.push(GradCheckRow::gpu(
        name("d_weight"),
        shape.clone(),
        &dw.download(ctx)?,
        &want_dw,
    ));
    if v.bias {
        rows.push(GradCheckRow::gpu(
            name("d_bias"),
            shape,
            &db.download(ctx)?,
            &want_db,
        ));
    }
    Ok(())
}

/// GPU-only rows for the weight-gradient kernel's other paths on lavapipe: input-channel blocks
/// that fill subgroups of 8 (shared dy loads), on maps of 12 and of 4 output columns (runs of 4).
const WIDE_VARIANTS: &[Variant] = &[
    Variant {
        name: "k3 s1, 32 channels",
        cout: 10,
        kernel: 3,
        stride: 1,
        pad: 1,
        split: &[32],
        bias: true,
    },
    Variant {
        name: "k3 s2, 32 channels",
        cout: 9,
        kernel: 3,
        stride: 2,
        pad: 1,
        split: &[32],
        bias: false,
    },
    Variant {
        name: "k3 s1 concat, 40 channels",
        cout: 8,
        kernel: 3,
        stride: 1,
        pad: 1,
        split: &[24, 16],
        bias: false,
    },
];

fn desc_of(v: &Variant) -> Conv2dDesc {
    Conv2dDesc {
        cin: v.split.iter().sum(),
        cout: v.cout,
        kernel: v.kernel,
        stride: v.stride,
        pad: v.pad,
    }
}

/// Every conv variant of the network: CPU backward vs finite differences on small shapes, and
/// the GPU forward and backward vs the CPU references at an odd size (13×13, batch 2: the scalar
/// kernels) and an even one (the vectorised kernels).
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let mut rows = Vec::new();
    for v in VARIANTS {
        let desc = desc_of(v);
        cpu_rows(v, desc, &mut rows, rng);
        gpu_rows(ctx, v, desc, 2, 13, None, &mut rows, rng)?;
        let even = if v.stride == 2 { 24 } else { 12 };
        gpu_rows(ctx, v, desc, 2, even, None, &mut rows, rng)?;
    }
    for v in WIDE_VARIANTS {
        let desc = desc_of(v);
        gpu_rows(ctx, v, desc, 2, 12 * v.stride, None, &mut rows, rng)?;
        gpu_rows(ctx, v, desc, 2, 4 * v.stride, None, &mut rows, rng)?;
    }
    // The 3×3 stride-1 weight gradient by the kernel the profile does not choose (dw3w is the
    // Cpu profile's): both are checked on every adapter, on 12×12 and 4×4 maps.
    for v in VARIANTS.iter().chain(WIDE_VARIANTS) {
        let desc = desc_of(v);
        if WeightTile::all_rows(&desc) {
            let other = !WeightTile::choose(ctx.profile, &desc).winograd;
            gpu_rows(ctx, v, desc, 2, 12, Some(other), &mut rows, rng)?;
            gpu_rows(ctx, v, desc, 2, 4, Some(other), &mut rows, rng)?;
        }
    }
    Ok(rows)
}
