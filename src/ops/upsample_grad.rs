//! Backward of bilinear ×2 upsampling (align_corners=True), [`crate::ops::upsample`].
//!
//! Along an axis `in → out = 2·in`, output `d` reads input pixel `g` with the hat weight
//! `max(0, 1 − |d·(in − 1) − g·(out − 1)| / (out − 1))` (1 for every `d` when `in == 1`); the 2-D
//! weight is the product of the two axes. The gradient is a gather: each input element sums, in a
//! fixed order (rows, then columns), the output gradients whose interpolation reads it, so the
//! result is deterministic. One invocation handles four neighbouring input pixels of a row,
//! reading the window of outputs they share once (about 10 loads per input pixel instead of 16).

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::upsample::{upsample_bilinear2x_output, upsample_bilinear2x_ref};

const SHADER: &str = "upsample_grad.wgsl";
const WORKGROUP: u32 = 64;
/// Input pixels of a row per invocation (the shader's `vec4` accumulator).
const BLOCK_W: usize = 4;

crate::uniform_struct! {
    struct Params {
        /// Invocations: N · C · H · ceil(W / 4).
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        /// ceil(in_w / 4).
        blocks_w: u32,
        /// 1: add to `grad_x`; 0: overwrite it.
        accumulate: u32,
    }
}

/// Records `grad_x (+)= Up×2ᵀ(grad_y)`: `grad_y` is `[N, C, 2H, 2W]`, `grad_x` `[N, C, H, W]`.
/// With `accumulate` the gradient is added to what `grad_x` holds, else it overwrites it.
pub fn upsample_bilinear2x_backward(
    rec: &mut Recorder,
    grad_y: &Tensor,
    grad_x: &Tensor,
    accumulate: bool,
) -> Result<()> {
    let (s, o) = (grad_x.shape(), grad_y.shape());
    let expected = upsample_bilinear2x_output(s);
    if o != expected {
        return Err(Error::shape(
            "upsample_bilinear2x_backward",
            format!("output gradient {o} should be {expected} for input gradient {s}"),
        ));
    }
    let blocks_w = s.w.div_ceil(BLOCK_W);
    let len = s.n * s.c * s.h * blocks_w;
    let groups = grid_1d(len, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        in_h: s.h as u32,
        in_w: s.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
        blocks_w: blocks_w as u32,
        accumulate: accumulate as u32,
    };
    let spec = ShaderSpec::new(
        SHADER,
        "upsample_bilinear2x_backward",
        &[Access::Read, Access::ReadWrite],
    );
    rec.dispatch(&spec, &params, &[grad_y, grad_x], groups)
}

/// Weight with which output `d` of an axis `input → output` reads input pixel `g`.
fn hat(d: usize, g: usize, input: usize, output: usize) -> f64 {
    if output <= 1 || input <= 1 {
        return 1.0;
    }
    let src = d as f64 * (input - 1) as f64 / (output - 1) as f64;
    (1.0 - (src - g as f64).abs()).max(0.0)
}

/// f64 CPU backward: the input gradient (`shape`, the forward's input shape) for the output
/// gradient `grad_y` (`[N, C, 2H, 2W]`), as a gather with the hat weights.
pub fn upsample_bilinear2x_backward_ref(shape: Shape, grad_y: &[f64]) -> Vec<f64> {
    let o = upsample_bilinear2x_output(shape);
    let mut gx = vec![0.0; shape.len()];
    let mut at = 0;
    for plane in 0..shape.n * shape.c {
        let base = plane * o.plane();
        for y in 0..shape.h {
            for x in 0..shape.w {
                let mut acc = 0.0;
                for oy in 0..o.h {
                    let wy = hat(oy, y, shape.h, o.h);
                    if wy == 0.0 {
                        continue;
                    }
                    for ox in 0..o.w {
                        let wx = hat(ox, x, shape.w, o.w);
                        acc += wy * wx * grad_y[base + oy * o.w + ox];
                    }
                }
                gx[at] = acc;
                at += 1;
            }
        }
    }
    gx
}

fn uniform(len: usize, rng: &mut Rng) -> Vec<f32> {
    (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Gradient checks: CPU backward vs finite differences of the CPU forward, and the GPU kernel
/// (overwrite and accumulate) vs the CPU backward, on odd, even and degenerate sizes. The op is
/// linear, so finite differences are exact up to rounding.
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let mut rows = Vec::new();
    for s in [
        Shape::new(1, 2, 5, 7),
        Shape::new(2, 2, 4, 6),
        Shape::new(1, 3, 1, 3),
        Shape::new(1, 1, 6, 1),
    ] {
        let o = upsample_bilinear2x_output(s);
        let shape = format!("{s}");
        let x = widen(&uniform(s.len(), rng));
        let w32 = uniform(o.len(), rng);
        let w = widen(&w32);
        let analytic = upsample_bilinear2x_backward_ref(s, &w);
        let numeric = finite_differences(|x| dot(&w, &upsample_bilinear2x_ref(s, x)), &x, 1e-5);
        rows.push(GradCheckRow::cpu(
            "upsample_bilinear2x / d_input",
            shape.clone(),
            &analytic,
            &numeric,
        ));

        let grad_y = Tensor::from_data(ctx, o, &w32, "upsample grad_y")?;
        let fresh = Tensor::filled(ctx, s, f32::NAN, "upsample grad_x")?;
        let preset32 = uniform(s.len(), rng);
        let acc = Tensor::from_data(ctx, s, &preset32, "upsample grad_x (accumulate)")?;
        let mut rec = Recorder::new(ctx);
        upsample_bilinear2x_backward(&mut rec, &grad_y, &fresh, false)?;
        upsample_bilinear2x_backward(&mut rec, &grad_y, &acc, true)?;
        rec.run()?;
        rows.push(GradCheckRow::gpu(
            "upsample_bilinear2x / d_input",
            shape.clone(),
            &fresh.download(ctx)?,
            &analytic,
        ));
        let want: Vec<f64> = preset32
            .iter()
            .zip(&analytic)
            .map(|(&p, &g)| p as f64 + g)
            .collect();
        rows.push(GradCheckRow::gpu(
            "upsample_bilinear2x / d_input (accumulate)",
            shape,
            &acc.download(ctx)?,
            &want,
        ));
    }
    Ok(rows)
}
