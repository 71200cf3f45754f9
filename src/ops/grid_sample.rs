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
//! 8 outputs (`paper`'s four affine connections at batch 1: 60 against 79 ms, 2026-12-14), and
//! was removed.

use crate::cpu::HostTensor;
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

/// CPU reference in f64.
///
/// # Panics
/// If the batch sizes differ or `uv` has fewer than 2 channels.
pub fn grid_sample_uv_ref(features: &HostTensor, uv: &HostTensor) -> HostTensor {
    let (f, g) = (features.shape, uv.shape);
    assert!(
        f.n == g.n && g.c >= 2,
        "grid_sample_uv_ref: features {f}, uv map {g}"
    );
    let mut out = HostTensor::zeros(Shape::new(f.n, f.c, g.h, g.w));
    for n in 0..g.n {
        for y in 0..g.h {
            for x in 0..g.w {
                let ix = uv.at(n, 0, y, x) as f64 * (f.w - 1) as f64;
                let iy = uv.at(n, 1, y, x) as f64 * (f.h - 1) as f64;
                let (x0, y0) = (ix.floor(), iy.floor());
                let (wx1, wy1) = (ix - x0, iy - y0);
                let corners = [
                    (x0, y0, (1.0 - wx1) * (1.0 - wy1)),
                    (x0 + 1.0, y0, wx1 * (1.0 - wy1)),
                    (x0, y0 + 1.0, (1.0 - wx1) * wy1),
                    (x0 + 1.0, y0 + 1.0, wx1 * wy1),
                ];
                let inside =
                    |cx: f64, cy: f64| cx >= 0.0 && cx < f.w as f64 && cy >= 0.0 && cy < f.h as f64;
                for c in 0..f.c {
                    let mut v = 0.0f64;
                    for &(cx, cy, w) in &corners {
                        if inside(cx, cy) {
                            v += w * features.at(n, c, cy as usize, cx as usize) as f64;
                        }
                    }
                    let i = out.index(n, c, y, x);
                    out.data[i] = v as f32;
                }
            }
        }
    }
    out
}
