//! Backward of the affine connection's grid sampling, [`crate::ops::grid_sample::grid_sample_uv`]
//! (PyTorch `grid_sample`, bilinear, zeros padding, align_corners=True, grid = 2·uv − 1).
//!
//! With `ix = uv0·(Wf − 1)`, `iy = uv1·(Hf − 1)`, corners `(x0 + {0,1}, y0 + {0,1})` and
//! weights `wx1 = ix − x0`, `wx0 = 1 − wx1` (likewise in y):
//! - feature gradient: `dF[n,c,corner] += w_corner · g[n,c,p]` for every grid pixel `p` and every
//!   corner inside the map. A scatter to arbitrary positions, made deterministic by giving one
//!   invocation a whole feature plane `(n, c)` and looping over the grid pixels in order.
//! - UV gradient: `duv0 = (Wf − 1) · Σ_c g · Σ_corners ∂w/∂ix · F`, `duv1` likewise with
//!   `(Hf − 1)`; corners outside the map read as 0 (zeros padding), so they contribute nothing.
//!   A gather over channels, one invocation per grid pixel. Channels ≥ 2 of the UV gradient are 0
//!   (or left as they are when accumulating): the forward does not read them.

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::grid_sample::{corners, grid_sample_uv_ref, inside, position};

const SHADER: &str = "grid_sample_grad.wgsl";
/// Small workgroups for the plane-per-invocation scatter: N·C can be as low as a few hundred.
const WORKGROUP_FEATURES: u32 = 16;
const WORKGROUP_UV: u32 = 64;

crate::uniform_struct! {
    struct Params {
        /// Invocations: N·C feature planes, or N·Hg·Wg grid pixels.
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        channels: u32,
        feat_h: u32,
        feat_w: u32,
        uv_c: u32,
        grid_h: u32,
        grid_w: u32,
        /// 1: add to the output gradient; 0: overwrite it.
        accumulate: u32,
        _pad: [u32; 3],
    }
}

const OP: &str = "grid_sample_uv_backward";

fn check(features: Shape, uv: Shape, grad_out: Shape, grad_f: Shape, grad_uv: Shape) -> Result<()> {
    if uv.n != features.n {
        return Err(Error::shape(
            OP,
            format!("features {features} and uv map {uv} differ in batch size"),
        ));
    }
    if uv.c < 2 {
        return Err(Error::shape(
            OP,
            format!("uv map {uv} needs at least 2 channels (x, y)"),
        ));
    }
    let out = Shape::new(features.n, features.c, uv.h, uv.w);
    if grad_out != out {
        return Err(Error::shape(
            OP,
            format!(
                "output gradient {grad_out} should be {out} for features {features} and uv map {uv}"
            ),
        ));
    }
    if grad_f != features {
        return Err(Error::shape(
            OP,
            format!("feature gradient {grad_f} should be {features}, the features' shape"),
        ));
    }
    if grad_uv != uv {
        return Err(Error::shape(
            OP,
            format!("uv gradient {grad_uv} should be {uv}, the uv map's shape"),
        ));
    }
    Ok(())
}

/// Records the backward of `out = grid_sample_uv(features, uv)`: `grad_features (+)= ∂L/∂features`
/// and `grad_uv (+)= ∂L/∂uv` for the output gradient `grad_out` (`[N, C, Hg, Wg]`).
/// `grad_features` has the features' shape, `grad_uv` the uv map's; each is overwritten, or added
/// to with its `accumulate_*` flag. Channels ≥ 2 of `grad_uv` get 0 when overwriting and are left
/// as they are when accumulating. Deterministic (no atomics): bit-identical run to run.
#[allow(clippy::too_many_arguments)]
pub fn grid_sample_uv_backward(
    rec: &mut Recorder,
    features: &Tensor,
    uv: &Tensor,
    grad_out: &Tensor,
    grad_features: &Tensor,
    accumulate_features: bool,
    grad_uv: &Tensor,
    accumulate_uv: bool,
) -> Result<()> {
    let (f, g) = (features.shape(), uv.shape());
    check(
        f,
        g,
        grad_out.shape(),
        grad_features.shape(),
        grad_uv.shape(),
    )?;
    let params = |len: usize, wg: u32, accumulate: bool| {
        let groups = grid_1d(len, wg);
        let p = Params {
            len: len as u32,
            row: groups[0] * wg,
            channels: f.c as u32,
            feat_h: f.h as u32,
            feat_w: f.w as u32,
            uv_c: g.c as u32,
            grid_h: g.h as u32,
            grid_w: g.w as u32,
            accumulate: accumulate as u32,
            _pad: [0; 3],
        };
        (p, groups)
    };
    let bindings = [Access::Read, Access::Read, Access::Read, Access::ReadWrite];

    let (p, groups) = params(f.n * f.c, WORKGROUP_FEATURES, accumulate_features);
    let spec = ShaderSpec::new(SHADER, "grid_sample_uv_backward_features", &bindings);
    rec.dispatch(&spec, &p, &[features, uv, grad_out, grad_features], groups)?;

    let (p, groups) = params(g.n * g.plane(), WORKGROUP_UV, accumulate_uv);
    let spec = ShaderSpec::new(SHADER, "grid_sample_uv_backward_uv", &bindings);
    rec.dispatch(&spec, &p, &[features, uv, grad_out, grad_uv], groups)
}

/// f64 CPU backward: `(∂L/∂features, ∂L/∂uv)` for the output gradient `grad_out`
/// (`[N, C, Hg, Wg]`); the uv gradient has `g`'s shape with zeros in channels ≥ 2.
pub fn grid_sample_uv_backward_ref(
    f: Shape,
    features: &[f64],
    g: Shape,
    uv: &[f64],
    grad_out: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let mut gf = vec![0.0; f.len()];
    let mut guv = vec![0.0; g.len()];
    for n in 0..g.n {
        for p in 0..g.plane() {
            let (ix, iy) = position(f, g, uv, n, p);
            let (mut gix, mut giy) = (0.0, 0.0);
            for k in corners(ix, iy) {
                if let Some(o) = inside(f, &k) {
                    for c in 0..f.c {
                        let plane = n * f.c + c;
                        let go = grad_out[plane * g.plane() + p];
                        let v = features[plane * f.plane() + o];
                        gf[plane * f.plane() + o] += k.w * go;
                        gix += k.dx * v * go;
                        giy += k.dy * v * go;
                    }
                }
            }
            let at = n * g.c * g.plane() + p;
            guv[at] = gix * (f.w - 1) as f64;
            guv[at + g.plane()] = giy * (f.h - 1) as f64;
        }
    }
    (gf, guv)
}

fn uniform(len: usize, lo: f32, hi: f32, rng: &mut Rng) -> Vec<f32> {
    (0..len).map(|_| rng.uniform(lo, hi)).collect()
}

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// A UV map with channels 0 and 1 uniform in `[lo, hi]` (beyond [0, 1] reaches the zero padding),
/// redrawn until the sample position is more than 1e-3 pixels away from integer coordinates: the
/// bilinear weights have kinks there, where finite differences are not valid. Channels ≥ 2 are
/// random and unused.
fn uv_map(f: Shape, g: Shape, lo: f32, hi: f32, rng: &mut Rng) -> Vec<f32> {
    let mut uv = uniform(g.len(), -1.0, 1.0, rng);
    for n in 0..g.n {
        for ch in 0..2 {
            let scale = if ch == 0 { f.w - 1 } else { f.h - 1 } as f64;
            for p in 0..g.plane() {
                let v = loop {
                    let v = rng.uniform(lo, hi);
                    let pos = v as f64 * scale;
                    if scale == 0.0 || (pos - pos.round()).abs() > 1e-3 {
                        break v;
                    }
                };
                uv[(n * g.c + ch) * g.plane() + p] = v;
            }
        }
    }
    uv
}

/// Gradient checks: CPU backward vs finite differences of the CPU forward for both gradients,
/// and the GPU kernels (overwrite and accumulate) vs the CPU backward. Positions lie inside, near
/// and beyond the border (uv in [−0.2, 1.2] and wider, so zero padding matters), with feature
/// maps smaller, larger and non-square relative to the grid.
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let mut rows = Vec::new();
    let cases = [
        (Shape::new(2, 3, 5, 6), Shape::new(2, 3, 4, 5), -0.2, 1.2),
        (Shape::new(1, 4, 7, 4), Shape::new(1, 2, 6, 6), -0.6, 1.6),
        (Shape::new(1, 2, 3, 3), Shape::new(1, 3, 8, 7), -0.1, 1.1),
        (Shape::new(2, 5, 9, 9), Shape::new(2, 3, 3, 3), 0.01, 0.99),
    ];
    for (f, g, lo, hi) in cases {
        let shape = format!("feat {f} uv {g}");
        let feat32 = uniform(f.len(), -1.0, 1.0, rng);
        let uv32 = uv_map(f, g, lo, hi, rng);
        let go32 = uniform(f.n * f.c * g.plane(), -1.0, 1.0, rng);
        let (feat, uv, go) = (widen(&feat32), widen(&uv32), widen(&go32));
        let (gf, guv) = grid_sample_uv_backward_ref(f, &feat, g, &uv, &go);

        let numeric =
            finite_differences(|x| dot(&go, &grid_sample_uv_ref(f, x, g, &uv)), &feat, 1e-5);
        rows.push(GradCheckRow::cpu(
            "grid_sample_uv / d_features",
            shape.clone(),
            &gf,
            &numeric,
        ));
        // h·(W − 1) ≤ 1e-5 pixels stays well inside the 1e-3 margin around the kinks.
        let numeric =
            finite_differences(|x| dot(&go, &grid_sample_uv_ref(f, &feat, g, x)), &uv, 1e-6);
        rows.push(GradCheckRow::cpu(
            "grid_sample_uv / d_uv",
            shape.clone(),
            &guv,
            &numeric,
        ));

        let t = |data: &[f32], s: Shape, label: &str| Tensor::from_data(ctx, s, data, label);
        let out_shape = Shape::new(f.n, f.c, g.h, g.w);
        let (tf, tuv, tgo) = (
            t(&feat32, f, "features")?,
            t(&uv32, g, "uv")?,
            t(&go32, out_shape, "grad_out")?,
        );
        let fresh_f = Tensor::filled(ctx, f, f32::NAN, "grad_features")?;
        let fresh_uv = Tensor::filled(ctx, g, f32::NAN, "grad_uv")?;
        let pre_f = uniform(f.len(), -1.0, 1.0, rng);
        let pre_uv = uniform(g.len(), -1.0, 1.0, rng);
        let acc_f = t(&pre_f, f, "grad_features (accumulate)")?;
        let acc_uv = t(&pre_uv, g, "grad_uv (accumulate)")?;
        let mut rec = Recorder::new(ctx);
        grid_sample_uv_backward(&mut rec, &tf, &tuv, &tgo, &fresh_f, false, &fresh_uv, false)?;
        grid_sample_uv_backward(&mut rec, &tf, &tuv, &tgo, &acc_f, true, &acc_uv, true)?;
        rec.run()?;
        let plus = |pre: &[f32], grad: &[f64]| -> Vec<f64> {
            pre.iter().zip(grad).map(|(&p, &g)| p as f64 + g).collect()
        };
        // Accumulating leaves channels ≥ 2 as they are: their gradient is 0.
        for (name, got, want) in [
            (
                "grid_sample_uv / d_features",
                fresh_f.download(ctx)?,
                gf.clone(),
            ),
            (
                "grid_sample_uv / d_uv",
                fresh_uv.download(ctx)?,
                guv.clone(),
            ),
            (
                "grid_sample_uv / d_features (accumulate)",
                acc_f.download(ctx)?,
                plus(&pre_f, &gf),
            ),
            (
                "grid_sample_uv / d_uv (accumulate)",
                acc_uv.download(ctx)?,
                plus(&pre_uv, &guv),
            ),
        ] {
            rows.push(GradCheckRow::gpu(name, shape.clone(), &got, &want));
        }
    }
    Ok(rows)
}
