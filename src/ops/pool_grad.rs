//! Max-pool backward for [`crate::ops::pool::max_pool2d`] (PyTorch semantics: padded positions
//! never win, the first maximum in row-major window order wins ties, NaN propagates).
//!
//! Gather form in two deterministic passes (`shaders/pool_grad.wgsl`): one invocation per
//! output window recomputes the element the forward picked (same rule as `shaders/pool.wgsl`) and
//! stores its index; then one invocation per input row adds `dy` of every window whose pick lies
//! in that row, in ascending (oy, ox) order. No atomics; each row of `grad_x` has one writer.

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::activation_grad::{to_f32, to_f64};
use crate::ops::pool::{check_pool, max_pool2d_argmax_ref, max_pool2d_output, max_pool2d_ref};

const SHADER: &str = "pool_grad.wgsl";
const WORKGROUP: u32 = 256;
/// Workgroup of the gather pass (one invocation per input row).
const ROW_GROUP: u32 = 64;
const OP: &str = "max_pool2d_backward";

crate::uniform_struct! {
    struct Params {
        /// Invocations: output windows (argmax pass) or input rows (gather pass).
        len: u32,
        row: u32,
        in_h: u32,
        in_w: u32,
        out_h: u32,
        out_w: u32,
        kernel: u32,
        stride: u32,
        pad: u32,
        accumulate: u32,
        _pad: [u32; 2],
    }
}

fn check(x: Shape, dy: Shape, dx: Shape, kernel: usize, stride: usize, pad: usize) -> Result<()> {
    check_pool(OP, "grad_y", x, dy, kernel, stride, pad)?;
    if dx != x {
        return Err(Error::shape(
            OP,
            format!("grad_x {dx} differs from input {x}"),
        ));
    }
    Ok(())
}

/// Records `grad_x (+)= dL/dx` of `max_pool2d(x, kernel, stride, pad)` given `grad_y`
/// (the pooled shape). Each input element receives the sum of `grad_y` over the windows whose
/// forward maximum it was. `accumulate`: add to `grad_x` instead of overwriting it.
#[allow(clippy::too_many_arguments)]
pub fn max_pool2d_backward(
    rec: &mut Recorder,
    x: &Tensor,
    grad_y: &Tensor,
    grad_x: &Tensor,
    kernel: usize,
    stride: usize,
    pad: usize,
    accumulate: bool,
) -> Result<()> {
    let (s, o) = (x.shape(), grad_y.shape());
    check(s, o, grad_x.shape(), kernel, stride, pad)?;
    let params = |len: usize, groups: [u32; 3]| Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        in_h: s.h as u32,
        in_w: s.w as u32,
        out_h: o.h as u32,
        out_w: o.w as u32,
        kernel: kernel as u32,
        stride: stride as u32,
        pad: pad as u32,
        accumulate: accumulate as u32,
        _pad: [0; 2],
    };
    // Indices within a plane, stored as u32 in a scratch buffer the recording keeps alive.
    let argmax = Tensor::empty(rec.ctx(), o, "max_pool2d argmax")?;
    let groups = grid_1d(o.len(), WORKGROUP);
    let spec = ShaderSpec::new(
        SHADER,
        "max_pool2d_argmax",
        &[Access::Read, Access::ReadWrite],
    );
    rec.dispatch(&spec, &params(o.len(), groups), &[x, &argmax], groups)?;
    let rows = s.n * s.c * s.h;
    let groups = grid_1d(rows, ROW_GROUP);
    let spec = ShaderSpec::new(
        SHADER,
        "max_pool2d_backward",
        &[Access::Read, Access::Read, Access::ReadWrite],
    );
    let mut p = params(rows, groups);
    p.row = groups[0] * ROW_GROUP;
    rec.dispatch(&spec, &p, &[&argmax, grad_y, grad_x], groups)
}

/// CPU backward in f64: `grad_x[argmax[o]] += grad_y[o]`, in output order.
pub fn max_pool2d_backward_ref(
    shape: Shape,
    x: &[f64],
    grad_y: &[f64],
    kernel: usize,
    stride: usize,
    pad: usize,
) -> Vec<f64> {
    let picks = max_pool2d_argmax_ref(shape, x, kernel, stride, pad);
    let mut dx = vec![0.0; shape.len()];
    for (&i, &g) in picks.iter().zip(grad_y) {
        dx[i] += g;
    }
    dx
}

/// Distinct values: a random permutation of `0..len` spaced `spacing` apart, jittered by less
/// than `spacing / 4`, so any two values differ by more than `spacing / 2` and the max of a
/// window is unique and stays put under an FD step.
pub(crate) fn distinct_values(len: usize, spacing: f64, rng: &mut Rng) -> Vec<f64> {
    let mut order: Vec<usize> = (0..len).collect();
    for i in (1..len).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    let offset = len as f64 * spacing / 2.0;
    order
        .into_iter()
        .map(|k| k as f64 * spacing - offset + (rng.next_f64() - 0.5) * spacing / 2.0)
        .collect()
}

/// Gradient checks for max-pool backward: CPU vs finite differences (inputs distinct, so the
/// argmax is stable under the FD step) and GPU vs CPU, including inputs with many ties.
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let mut rows = Vec::new();
    for (shape, k, s, p) in [
        (Shape::new(2, 3, 9, 8), 3, 2, 1),
        (Shape::new(1, 2, 7, 7), 2, 2, 0),
        (Shape::new(1, 2, 6, 5), 3, 1, 1),
    ] {
        let name = format!("max_pool2d k{k} s{s} p{p}");
        let o = max_pool2d_output(shape, k, s, p);
        // Values 1e-2 apart (after f32 rounding still > 4e-3): FD with h = 1e-6 never moves the
        // argmax.
        let x = to_f64(&to_f32(&distinct_values(shape.len(), 1e-2, rng)));
        let w: Vec<f64> = to_f64(
            &(0..o.len())
                .map(|_| rng.uniform(-1.0, 1.0))
                .collect::<Vec<_>>(),
        );
        let analytic = max_pool2d_backward_ref(shape, &x, &w, k, s, p);
        let numeric = finite_differences(|x| dot(&w, &max_pool2d_ref(shape, x, k, s, p)), &x, 1e-6);
        rows.push(GradCheckRow::cpu(
            format!("{name} / d_x"),
            shape.to_string(),
            &analytic,
            &numeric,
        ));
        let got = run_gpu(ctx, shape, &to_f32(&x), &to_f32(&w), k, s, p)?;
        rows.push(GradCheckRow::gpu(
            format!("{name} / d_x"),
            shape.to_string(),
            &got,
            &analytic,
        ));
        // Ties: values from {−1, 0, 1}; the gradient must go to the element the forward picked.
        let xt: Vec<f64> = (0..shape.len())
            .map(|_| (rng.next_u64() % 3) as f64 - 1.0)
            .collect();
        let cpu = max_pool2d_backward_ref(shape, &xt, &w, k, s, p);
        let got = run_gpu(ctx, shape, &to_f32(&xt), &to_f32(&w), k, s, p)?;
        rows.push(GradCheckRow::gpu(
            format!("{name} / d_x ties"),
            shape.to_string(),
            &got,
            &cpu,
        ));
    }
    Ok(rows)
}

fn run_gpu(
    ctx: &GpuContext,
    shape: Shape,
    x: &[f32],
    dy: &[f32],
    k: usize,
    s: usize,
    p: usize,
) -> Result<Vec<f32>> {
    let o = max_pool2d_output(shape, k, s, p);
    let xt = Tensor::from_data(ctx, shape, x, "gradcheck x")?;
    let gt = Tensor::from_data(ctx, o, dy, "gradcheck grad_y")?;
    let out = Tensor::filled(ctx, shape, f32::NAN, "gradcheck grad_x")?;
    let mut rec = Recorder::new(ctx);
    max_pool2d_backward(&mut rec, &xt, &gt, &out, k, s, p, false)?;
    rec.run()?;
    out.download(ctx)
}
