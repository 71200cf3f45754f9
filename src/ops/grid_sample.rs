//! Sampling a feature map at the positions a UV map gives: the decoder's affine connection.
//!
//! Exactly PyTorch's `grid_sample(features, grid, mode='bilinear', padding_mode='zeros',
//! align_corners=True)` with `grid[n, y, x] = (2·uv[n,0,y,x] − 1, 2·uv[n,1,y,x] − 1)`: channel 0
//! of the UV map is x (width), channel 1 is y (height), and the sample position in pixels is
//! `ix = uv0·(Wf − 1)`, `iy = uv1·(Hf − 1)`. Each of the four bilinear corners
//! `(⌊ix⌋ + {0,1}, ⌊iy⌋ + {0,1})` contributes `feature · weight` where it lies inside the map and
//! nothing where it does not, so positions partly or wholly outside fade to zero.
//!
//! The decoder upsamples the sampled map ×2 next (`ops::upsample`). A kernel that fused the two
//! (one invocation per grid cell, 16 feature loads per channel, its 1–3 × 1–3 outputs stored as
//! scalars) was slower on lavapipe than the two kernels in turn once the upsampling wrote runs of
//! 8 outputs, and was removed (docs/performance.md).

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, KernelProfile, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "grid_sample.wgsl";
const WORKGROUP: u32 = 256;

crate::uniform_struct! {
    struct Params {
        /// Invocations: N · chunks · grid_h · grid_w.
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        channels: u32,
        /// Channels one invocation handles (the bilinear weights are computed once for them).
        chunk: u32,
        /// ceil(channels / chunk).
        chunks: u32,
        feat_h: u32,
        feat_w: u32,
        uv_c: u32,
        grid_h: u32,
        grid_w: u32,
        out_h: u32,
        out_w: u32,
    }
}

fn check(
    op: &str,
    features: Shape,
    uv: Shape,
    out: Shape,
    expected_hw: (usize, usize),
) -> Result<()> {
    if uv.n != features.n {
        return Err(Error::shape(
            op,
            format!("features {features} and uv map {uv} differ in batch size"),
        ));
    }
    if uv.c < 2 {
        return Err(Error::shape(
            op,
            format!("uv map {uv} needs at least 2 channels (x, y)"),
        ));
    }
    let expected = Shape::new(features.n, features.c, expected_hw.0, expected_hw.1);
    if out != expected {
        return Err(Error::shape(
            op,
            format!("output {out} should be {expected} for features {features} and uv map {uv}"),
        ));
    }
    Ok(())
}

fn record(rec: &mut Recorder, features: &Tensor, uv: &Tensor, out: &Tensor) -> Result<()> {
    let (f, g, o) = (features.shape(), uv.shape(), out.shape());
    // Large channel runs amortise the weights on a CPU driver; a GPU wants more invocations.
    let per = match rec.ctx().profile {
        KernelProfile::Cpu => 16,
        KernelProfile::Gpu => 4,
    };
    let chunk = f.c.min(per);
    let chunks = f.c.div_ceil(chunk);
    let len = g.n * chunks * g.plane();
    let groups = grid_1d(len, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        channels: f.c as u32,
        chunk: chunk as u32,
        chunks: chunks as u32,
        feat_h: f.h as u32,
        feat_w: f.w as u32,
        uv_c: g.c as u32,
        grid_h: g.h as u32,
        grid_w: g.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
    };
    let spec = ShaderSpec::new(
        SHADER,
        "grid_sample_uv",
        &[Access::Read, Access::Read, Access::ReadWrite],
    );
    rec.dispatch(&spec, &params, &[features, uv, out], groups)
}

/// Records `out = grid_sample(features, 2·uv[:, :2] − 1)` (bilinear, zeros, align_corners=True).
/// `features` is `[N, C, Hf, Wf]`, `uv` `[N, Cuv ≥ 2, Hg, Wg]`, `out` `[N, C, Hg, Wg]`.
pub fn grid_sample_uv(
    rec: &mut Recorder,
    features: &Tensor,
    uv: &Tensor,
    out: &Tensor,
) -> Result<()> {
    let g = uv.shape();
    check(
        "grid_sample_uv",
        features.shape(),
        g,
        out.shape(),
        (g.h, g.w),
    )?;
    record(rec, features, uv, out)
}

// ---------------------------------------------------------------------------------------------
// f64 CPU reference.

/// One bilinear corner of a sample: position, weight, and ∂weight/∂ix, ∂weight/∂iy.
pub(crate) struct Corner {
    pub(crate) x: i64,
    pub(crate) y: i64,
    pub(crate) w: f64,
    pub(crate) dx: f64,
    pub(crate) dy: f64,
}

pub(crate) fn corners(ix: f64, iy: f64) -> [Corner; 4] {
    let (x0, y0) = (ix.floor(), iy.floor());
    let (wx1, wy1) = (ix - x0, iy - y0);
    let (wx0, wy0) = (1.0 - wx1, 1.0 - wy1);
    let (x0, y0) = (x0 as i64, y0 as i64);
    [
        Corner {
            x: x0,
            y: y0,
            w: wx0 * wy0,
            dx: -wy0,
            dy: -wx0,
        },
        Corner {
            x: x0 + 1,
            y: y0,
            w: wx1 * wy0,
            dx: wy0,
            dy: -wx1,
        },
        Corner {
            x: x0,
            y: y0 + 1,
            w: wx0 * wy1,
            dx: -wy1,
            dy: wx0,
        },
        Corner {
            x: x0 + 1,
            y: y0 + 1,
            w: wx1 * wy1,
            dx: wy1,
            dy: wx1,
        },
    ]
}

/// Sample position in pixels of grid pixel `p` of batch item `n`.
pub(crate) fn position(f: Shape, g: Shape, uv: &[f64], n: usize, p: usize) -> (f64, f64) {
    let at = n * g.c * g.plane() + p;
    (
        uv[at] * (f.w - 1) as f64,
        uv[at + g.plane()] * (f.h - 1) as f64,
    )
}

/// The flat offset of corner `k` inside a feature plane, where it lies inside the map.
pub(crate) fn inside(f: Shape, k: &Corner) -> Option<usize> {
    (k.x >= 0 && k.y >= 0 && (k.x as usize) < f.w && (k.y as usize) < f.h)
        .then(|| k.y as usize * f.w + k.x as usize)
}

/// f64 CPU forward: `features` laid out as `f`, `uv` as `g`; returns `[N, C, Hg, Wg]`.
pub fn grid_sample_uv_ref(f: Shape, features: &[f64], g: Shape, uv: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; f.n * f.c * g.plane()];
    for n in 0..g.n {
        for p in 0..g.plane() {
            let (ix, iy) = position(f, g, uv, n, p);
            for k in corners(ix, iy) {
                if let Some(o) = inside(f, &k) {
                    for c in 0..f.c {
                        let plane = n * f.c + c;
                        out[plane * g.plane() + p] += k.w * features[plane * f.plane() + o];
                    }
                }
            }
        }
    }
    out
}
