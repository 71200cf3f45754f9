//! Bilinear ×2 upsampling, exactly PyTorch's
//! `F.interpolate(x, scale_factor=2, mode='bilinear', align_corners=True)`.
//!
//! Output pixel `d` of an axis of `in` → `out = 2·in` samples source coordinate
//! `d·(in − 1)/(out − 1)` (0 when `out == 1`), blending the two neighbouring input pixels. The
//! shader runs one invocation per run of 8 outputs of a row, with the taps split into integer
//! part and fraction exactly, in integers.
//!
//! On lavapipe this beats one invocation per input cell, which wrote its 1–3 × 1–3 outputs as
//! scalars and paid four integer divisions per cell (`cargo bench --bench sampling`,
//! docs/performance.md).

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "upsample.wgsl";
const WORKGROUP: u32 = 64;

crate::uniform_struct! {
    struct Params {
        /// Invocations: runs of 8 outputs, ⌈out_w / 8⌉ per output row.
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        runs: u32,
        _pad: u32,
    }
}

/// The shape [`upsample_bilinear2x`] writes for input `shape`.
pub fn upsample_bilinear2x_output(shape: Shape) -> Shape {
    Shape::new(shape.n, shape.c, 2 * shape.h, 2 * shape.w)
}

/// Records `out = Up×2(x)`; `out` is `[N, C, 2H, 2W]` for `x` `[N, C, H, W]`.
pub fn upsample_bilinear2x(rec: &mut Recorder, x: &Tensor, out: &Tensor) -> Result<()> {
    let (s, o) = (x.shape(), out.shape());
    let expected = upsample_bilinear2x_output(s);
    if o != expected {
        return Err(Error::shape(
            "upsample_bilinear2x",
            format!("output {o} should be {expected} for input {s}"),
        ));
    }
    let runs = o.w.div_ceil(8);
    let len = o.n * o.c * o.h * runs;
    if len > u32::MAX as usize / 2 {
        return Err(Error::shape(
            "upsample_bilinear2x",
            format!("output {o} is too large"),
        ));
    }
    let groups = grid_1d(len, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        in_h: s.h as u32,
        in_w: s.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
        runs: runs as u32,
        _pad: 0,
    };
    // Whole runs of 8 in every row: stored as vec4s.
    let spec = ShaderSpec::new(
        SHADER,
        "upsample_bilinear2x",
        &[Access::Read, Access::ReadWrite],
    )
    .with_constant("VEC", (o.w % 8 == 0) as u32);
    rec.dispatch(&spec, &params, &[x, out], groups)
}

// ---------------------------------------------------------------------------------------------
// f64 CPU reference.

/// The two source taps and weights of output `d` (as the forward reference forms them).
fn taps(d: usize, input: usize, output: usize) -> [(usize, f64); 2] {
    let src = if output > 1 {
        d as f64 * (input - 1) as f64 / (output - 1) as f64
    } else {
        0.0
    };
    let i0 = (src.floor() as usize).min(input - 1);
    let i1 = (i0 + 1).min(input - 1);
    let l1 = src - i0 as f64;
    [(i0, 1.0 - l1), (i1, l1)]
}

/// f64 CPU forward: `x` is `[N, C, H, W]` as laid out in `shape`; returns `[N, C, 2H, 2W]`.
pub fn upsample_bilinear2x_ref(shape: Shape, x: &[f64]) -> Vec<f64> {
    let o = upsample_bilinear2x_output(shape);
    let mut out = vec![0.0; o.len()];
    let mut at = 0;
    for plane in 0..shape.n * shape.c {
        let base = plane * shape.plane();
        for oy in 0..o.h {
            let ty = taps(oy, shape.h, o.h);
            for ox in 0..o.w {
                let tx = taps(ox, shape.w, o.w);
                let mut v = 0.0;
                for &(y, wy) in &ty {
                    for &(xx, wx) in &tx {
                        v += wy * wx * x[base + y * shape.w + xx];
                    }
                }
                out[at] = v;
                at += 1;
            }
        }
    }
    out
}
