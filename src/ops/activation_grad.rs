//! Activation backward and the small element-wise utilities a backward pass needs: gradient
//! accumulation (`dst += scale·src`), fill and copy.
//!
//! The activation gradient is taken from the activation's OUTPUT `y` (what the forward keeps):
//! ReLU' = `[y > 0]`, sigmoid' = `y·(1 − y)`, identity' = 1. Every kernel is element-wise with
//! one writer per element, so results are deterministic.

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, KernelProfile, Recorder, ShaderSpec, Shape, Tensor};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::conv2d::Activation;

const SHADER: &str = "activation_grad.wgsl";
const WORKGROUP: u32 = 256;

crate::uniform_struct! {
    struct Params {
        len: u32,
        /// Invocations per row of the dispatch grid.
        row: u32,
        /// Invocations in all; invocation i handles elements i, i + count, ...
        count: u32,
        /// Elements per invocation.
        per: u32,
        act: u32,
        accumulate: u32,
        value: f32,
        _pad: u32,
    }
}

/// The shader's code for an activation.
pub(crate) fn act_code(act: Activation) -> u32 {
    match act {
        Activation::None => 0,
        Activation::Relu => 1,
        Activation::Sigmoid => 2,
    }
}

/// Elements per invocation: long runs on a CPU driver (index arithmetic is paid per
/// invocation), short ones on a GPU.
fn per_invocation(profile: KernelProfile) -> usize {
    match profile {
        KernelProfile::Cpu => 16,
        KernelProfile::Gpu => 4,
    }
}

#[allow(clippy::too_many_arguments)]
fn record(
    rec: &mut Recorder,
    entry: &'static str,
    storage: &[Access],
    buffers: &[&Tensor],
    len: usize,
    act: u32,
    accumulate: bool,
    value: f32,
) -> Result<()> {
    if len > u32::MAX as usize / 2 {
        return Err(Error::shape(entry, format!("{len} elements are too many")));
    }
    let per = per_invocation(rec.ctx().profile).min(len.max(1));
    let count = len.div_ceil(per);
    let groups = grid_1d(count, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        count: count as u32,
        per: per as u32,
        act,
        accumulate: accumulate as u32,
        value,
        _pad: 0,
    };
    let spec = ShaderSpec::new(SHADER, entry, storage);
    rec.dispatch(&spec, &params, buffers, groups)
}

fn same_len(op: &str, a: (&str, Shape), b: (&str, Shape)) -> Result<()> {
    if a.1.len() != b.1.len() {
        return Err(Error::shape(
            op,
            format!(
                "{} {} and {} {} differ in size ({} vs {} elements)",
                a.0,
                a.1,
                b.0,
                b.1,
                a.1.len(),
                b.1.len()
            ),
        ));
    }
    Ok(())
}

/// Records `grad_x (+)= grad_y · act'(y)` from the activation's output `y`. All three tensors
/// have the same shape. `accumulate`: add to `grad_x` instead of overwriting it.
pub fn activation_backward(
    rec: &mut Recorder,
    act: Activation,
    y: &Tensor,
    grad_y: &Tensor,
    grad_x: &Tensor,
    accumulate: bool,
) -> Result<()> {
    const OP: &str = "activation_backward";
    for (name, t) in [("grad_y", grad_y), ("grad_x", grad_x)] {
        if t.shape() != y.shape() {
            return Err(Error::shape(
                OP,
                format!("{name} {} differs from y {}", t.shape(), y.shape()),
            ));
        }
    }
    record(
        rec,
        OP,
        &[Access::Read, Access::Read, Access::ReadWrite],
        &[y, grad_y, grad_x],
        y.shape().len(),
        act_code(act),
        accumulate,
        0.0,
    )
}

/// Records `dst += scale · src` (equal element counts; shapes may differ, e.g. a flat view).
pub fn accumulate(rec: &mut Recorder, src: &Tensor, dst: &Tensor, scale: f32) -> Result<()> {
    same_len("accumulate", ("src", src.shape()), ("dst", dst.shape()))?;
    record(
        rec,
        "accumulate",
        &[Access::Read, Access::ReadWrite],
        &[src, dst],
        dst.shape().len(),
        0,
        true,
        scale,
    )
}

/// Records `dst = value` everywhere.
pub fn fill(rec: &mut Recorder, dst: &Tensor, value: f32) -> Result<()> {
    record(
        rec,
        "fill",
        &[Access::ReadWrite],
        &[dst],
        dst.shape().len(),
        0,
        false,
        value,
    )
}

/// Records `dst = src` (equal element counts).
pub fn copy(rec: &mut Recorder, src: &Tensor, dst: &Tensor) -> Result<()> {
    same_len("copy", ("src", src.shape()), ("dst", dst.shape()))?;
    record(
        rec,
        "copy",
        &[Access::Read, Access::ReadWrite],
        &[src, dst],
        dst.shape().len(),
        0,
        false,
        0.0,
    )
}

// ---------------------------------------------------------------------------------------------
// CPU references (f64)

/// The activation itself, in f64.
pub fn activation_value(act: Activation, v: f64) -> f64 {
    match act {
        Activation::None => v,
        Activation::Relu => v.max(0.0),
        Activation::Sigmoid => 1.0 / (1.0 + (-v).exp()),
    }
}

/// The activation's derivative expressed through its output `y`.
pub fn activation_grad_from_output(act: Activation, y: f64) -> f64 {
    match act {
        Activation::None => 1.0,
        Activation::Relu => {
            if y > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Activation::Sigmoid => y * (1.0 - y),
    }
}

/// Element-wise forward in f64.
pub fn activation_ref(act: Activation, x: &[f64]) -> Vec<f64> {
    x.iter().map(|&v| activation_value(act, v)).collect()
}

/// CPU backward: `grad_x = grad_y · act'(y)` from the output `y`.
pub fn activation_backward_ref(act: Activation, y: &[f64], grad_y: &[f64]) -> Vec<f64> {
    y.iter()
        .zip(grad_y)
        .map(|(&y, &g)| g * activation_grad_from_output(act, y))
        .collect()
}

/// Random values in [−1, 1) whose magnitude is at least `margin` (inputs kept away from the
/// ReLU kink so that finite differences are valid).
pub(crate) fn away_from_zero(len: usize, margin: f64, rng: &mut Rng) -> Vec<f64> {
    (0..len)
        .map(|_| loop {
            let v = rng.uniform(-1.0, 1.0) as f64;
            if v.abs() >= margin {
                break v;
            }
        })
        .collect()
}

/// f64 values rounded to f32 (GPU checks feed both sides the same numbers).
pub(crate) fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

pub(crate) fn to_f64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Gradient checks: ReLU / sigmoid / identity backward, CPU vs finite differences and GPU vs CPU
/// (the GPU rows in accumulate mode too).
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let shape = Shape::new(2, 3, 5, 7);
    let len = shape.len();
    let mut rows = Vec::new();
    for act in [Activation::None, Activation::Relu, Activation::Sigmoid] {
        let name = format!("activation {act:?}");
        // Inputs at least 1e-3 from 0: the ReLU kink stays outside the FD stencil (h = 1e-6).
        let x: Vec<f64> = to_f64(&to_f32(&away_from_zero(len, 1e-3, rng)));
        let w: Vec<f64> = (0..len).map(|_| rng.uniform(-1.0, 1.0) as f64).collect();
        let y = activation_ref(act, &x);
        let analytic = activation_backward_ref(act, &y, &w);
        let numeric = finite_differences(|x| dot(&w, &activation_ref(act, x)), &x, 1e-6);
        rows.push(GradCheckRow::cpu(
            format!("{name} / d_x"),
            shape.to_string(),
            &analytic,
            &numeric,
        ));
        // GPU: y and grad_y rounded to f32, fed to both sides.
        let y32 = to_f32(&y);
        let g32 = to_f32(&w);
        let cpu = activation_backward_ref(act, &to_f64(&y32), &to_f64(&g32));
        let yt = Tensor::from_data(ctx, shape, &y32, "gradcheck y")?;
        let gt = Tensor::from_data(ctx, shape, &g32, "gradcheck grad_y")?;
        let out = Tensor::filled(ctx, shape, f32::NAN, "gradcheck grad_x")?;
        let preset: Vec<f32> = (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let acc = Tensor::from_data(ctx, shape, &preset, "gradcheck grad_x acc")?;
        let mut rec = Recorder::new(ctx);
        activation_backward(&mut rec, act, &yt, &gt, &out, false)?;
        activation_backward(&mut rec, act, &yt, &gt, &acc, true)?;
        rec.run()?;
        let (got, got_acc) = {
            let mut v = crate::gpu::download_many(ctx, &[&out, &acc])?;
            let b = v.remove(1);
            (v.remove(0), b)
        };
        rows.push(GradCheckRow::gpu(
            format!("{name} / d_x"),
            shape.to_string(),
            &got,
            &cpu,
        ));
        let cpu_acc: Vec<f64> = cpu
            .iter()
            .zip(&preset)
            .map(|(a, &b)| a + b as f64)
            .collect();
        rows.push(GradCheckRow::gpu(
            format!("{name} / d_x accumulate"),
            shape.to_string(),
            &got_acc,
            &cpu_acc,
        ));
    }
    Ok(rows)
}
