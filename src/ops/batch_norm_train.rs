//! Batch normalisation for training, PyTorch `BatchNorm2d` semantics (eps 1e-5, momentum 0.1),
//! with the epilogue `y = act(bn(x) (+ residual))` of a ResNet block fused in.
//!
//! * [`BnMode::Train`]: normalises with the batch mean and the *biased* batch variance over
//!   (N, H, W), saves mean and 1/sqrt(var + eps) for the backward, and updates
//!   `running = (1 − momentum)·running + momentum·batch_stat` with the *unbiased* variance.
//! * [`BnMode::Frozen`] (eval): normalises with the running statistics and updates nothing; its
//!   backward treats them as constants.
//!
//! Reductions (`shaders/batch_norm_train.wgsl`) are deterministic two-pass sums: one invocation
//! per segment of a channel plane summing it in order, then one per channel adding those.
//! A forward is 3 dispatches in train mode (partials, finalize, apply) and 1 frozen; a backward
//! is 3 (partials, finalize, input gradient).

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{
    download_many, grid_1d, Access, GpuContext, KernelProfile, Recorder, ShaderSpec, Shape, Tensor,
};
use crate::gradcheck::{dot, finite_differences, GradCheckRow};
use crate::ops::activation_grad::{
    act_code, activation_grad_from_output, activation_value, to_f32, to_f64,
};
use crate::ops::conv2d::Activation;

const SHADER: &str = "batch_norm_train.wgsl";
const OP: &str = "batch_norm_train";
/// PyTorch's default `eps`.
pub const BN_EPS: f32 = 1e-5;
/// PyTorch's default `momentum`.
pub const BN_MOMENTUM: f32 = 0.1;
const ELEMENTWISE_GROUP: u32 = 256;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BnMode {
    Train,
    Frozen,
}

crate::uniform_struct! {
    struct Params {
        batch: u32,
        channels: u32,
        plane: u32,
        segs: u32,
        seg_len: u32,
        segs_e: u32,
        per_e: u32,
        len_e: u32,
        row: u32,
        frozen: u32,
        accumulate_x: u32,
        accumulate_res: u32,
        eps: f32,
        momentum: f32,
        count: f32,
        unbias: f32,
        len_r: u32,
        row_r: u32,
        _pad: [u32; 2],
    }
}

/// Reduction workgroup size and the segment length one invocation sums, per adapter kind.
fn reduction_tile(profile: KernelProfile) -> (u32, usize) {
    match profile {
        KernelProfile::Cpu => (32, 256),
        KernelProfile::Gpu => (64, 64),
    }
}

/// Elements per invocation of the element-wise kernels.
/// Values per storage access of the element-wise passes: 4 where the planes are a multiple of
/// 4 (`V4` in the shader), else 1.
fn lanes(x: Shape) -> usize {
    if x.plane() % 4 == 0 {
        4
    } else {
        1
    }
}

fn v4(x: Shape) -> u32 {
    (lanes(x) == 4) as u32
}

fn elements_per_invocation(profile: KernelProfile) -> usize {
    match profile {
        KernelProfile::Cpu => 16,
        KernelProfile::Gpu => 2,
    }
}

/// A trainable batch-norm layer: parameters, running statistics and the batch statistics the
/// last train-mode forward saved. All per-channel tensors are `[1, C, 1, 1]`.
pub struct BatchNormTrain {
    pub channels: usize,
    pub gamma: Tensor,
    pub beta: Tensor,
    pub running_mean: Tensor,
    pub running_var: Tensor,
    /// Batch mean of the last train-mode forward.
    pub saved_mean: Tensor,
    /// 1/sqrt(biased batch var + eps) of the last train-mode forward.
    pub saved_invstd: Tensor,
    /// Bound where a kernel's optional read-write binding is unused.
    dummy: Tensor,
}

impl BatchNormTrain {
    pub fn new(
        ctx: &GpuContext,
        gamma: &[f32],
        beta: &[f32],
        running_mean: &[f32],
        running_var: &[f32],
    ) -> Result<Self> {
        let c = gamma.len();
        if c == 0 || beta.len() != c || running_mean.len() != c || running_var.len() != c {
            return Err(Error::shape(
                OP,
                format!(
                    "gamma, beta, running_mean and running_var need the same non-zero length; {c}, {}, {} and {} given",
                    beta.len(),
                    running_mean.len(),
                    running_var.len()
                ),
            ));
        }
        let shape = Shape::new(1, c, 1, 1);
        Ok(Self {
            channels: c,
            gamma: Tensor::from_data(ctx, shape, gamma, "bn gamma")?,
            beta: Tensor::from_data(ctx, shape, beta, "bn beta")?,
            running_mean: Tensor::from_data(ctx, shape, running_mean, "bn running_mean")?,
            running_var: Tensor::from_data(ctx, shape, running_var, "bn running_var")?,
            saved_mean: Tensor::filled(ctx, shape, 0.0, "bn saved mean")?,
            saved_invstd: Tensor::filled(ctx, shape, 1.0, "bn saved invstd")?,
            // One vec4: the kernels may read it as a vec4 array.
            dummy: Tensor::filled(ctx, Shape::flat(4), 0.0, "bn dummy")?,
        })
    }

    fn check_input(&self, x: Shape, mode: BnMode) -> Result<()> {
        if x.c != self.channels {
            return Err(Error::shape(
                OP,
                format!(
                    "input {x} has {} channels, the layer {}",
                    x.c, self.channels
                ),
            ));
        }
        if mode == BnMode::Train && x.n * x.plane() < 2 {
            return Err(Error::shape(
                OP,
                format!("train mode needs more than one value per channel, input {x}"),
            ));
        }
        if x.len() > (u32::MAX / 4) as usize {
            return Err(Error::shape(OP, format!("input {x} is too large")));
        }
        Ok(())
    }

    fn same(name: &str, t: &Tensor, x: Shape) -> Result<()> {
        if t.shape() != x {
            return Err(Error::shape(
                OP,
                format!("{name} {} differs from x {x}", t.shape()),
            ));
        }
        Ok(())
    }

    /// The statistics a mode normalises with: (mean, second) where second is the saved inverse
    /// std (train) or the running variance (frozen).
    fn stats(&self, mode: BnMode) -> (&Tensor, &Tensor) {
        match mode {
            BnMode::Train => (&self.saved_mean, &self.saved_invstd),
            BnMode::Frozen => (&self.running_mean, &self.running_var),
        }
    }

    /// The parameters, the element-wise grid, the reduction grid and its workgroup size.
    fn params(&self, rec: &Recorder, x: Shape, mode: BnMode) -> (Params, [u32; 3], [u32; 3], u32) {
        let profile = rec.ctx().profile;
        let (wg, target) = reduction_tile(profile);
        // The kernels count vec4s where the planes allow (`V4`); as many invocations either way.
        let plane = x.plane();
        let units = plane / lanes(x);
        let segs = plane.div_ceil(target);
        let seg_len = units.div_ceil(segs);
        let segs_e = plane.div_ceil(elements_per_invocation(profile));
        let per_e = units.div_ceil(segs_e);
        let len_e = x.n * x.c * segs_e;
        let groups = grid_1d(len_e, ELEMENTWISE_GROUP);
        let len_r = x.c * x.n * segs;
        let groups_r = grid_1d(len_r, wg);
        let count = (x.n * plane) as f64;
        let params = Params {
            batch: x.n as u32,
            channels: x.c as u32,
            plane: units as u32,
            segs: segs as u32,
            seg_len: seg_len as u32,
            segs_e: segs_e as u32,
            per_e: per_e as u32,
            len_e: len_e as u32,
            row: groups[0] * ELEMENTWISE_GROUP,
            frozen: (mode == BnMode::Frozen) as u32,
            accumulate_x: 0,
            accumulate_res: 0,
            eps: BN_EPS,
            momentum: BN_MOMENTUM,
            count: count as f32,
            unbias: if count > 1.0 {
                (count / (count - 1.0)) as f32
            } else {
                1.0
            },
            len_r: len_r as u32,
            row_r: groups_r[0] * wg,
            _pad: [0; 2],
        };
        (params, groups, groups_r, wg)
    }

    /// Records `y = act(bn(x) (+ residual))` (act any [`Activation`]; the network uses None and
    /// Relu). Train mode also saves the batch mean / inverse std and updates the running
    /// statistics (each time the recording is submitted).
    pub fn record_forward(
        &self,
        rec: &mut Recorder,
        mode: BnMode,
        x: &Tensor,
        residual: Option<&Tensor>,
        act: Activation,
        y: &Tensor,
    ) -> Result<()> {
        let s = x.shape();
        self.check_input(s, mode)?;
        Self::same("y", y, s)?;
        if let Some(r) = residual {
            Self::same("residual", r, s)?;
        }
        let (params, groups, groups_r, wg) = self.params(rec, s, mode);
        if mode == BnMode::Train {
            let parts = s.c * s.n * params.segs as usize;
            let partials = Tensor::empty(rec.ctx(), Shape::flat(2 * parts), "bn stats partials")?;
            let spec = ShaderSpec::new(
                SHADER,
                "bn_stats_partial",
                &[Access::Read, Access::ReadWrite],
            )
            .with_constant("WG", wg)
            .with_constant("V4", v4(s));
            rec.dispatch(&spec, &params, &[x, &partials], groups_r)?;
            let spec = ShaderSpec::new(
                SHADER,
                "bn_stats_finalize",
                &[
                    Access::Read,
                    Access::Read,
                    Access::ReadWrite,
                    Access::ReadWrite,
                    Access::ReadWrite,
                    Access::ReadWrite,
                ],
            )
            .with_constant("V4", v4(s));
            rec.dispatch(
                &spec,
                &params,
                &[
                    x,
                    &partials,
                    &self.saved_mean,
                    &self.saved_invstd,
                    &self.running_mean,
                    &self.running_var,
                ],
                [s.c.div_ceil(64) as u32, 1, 1],
            )?;
        }
        let (stats, stat2) = self.stats(mode);
        let spec = ShaderSpec::new(
            SHADER,
            "bn_apply",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
            ],
        )
        .with_constant("ACT", act_code(act))
        .with_constant("RESIDUAL", residual.is_some() as u32)
        .with_constant("V4", v4(s));
        rec.dispatch(
            &spec,
            &params,
            &[
                x,
                residual.unwrap_or(x),
                stats,
                stat2,
                &self.gamma,
                &self.beta,
                y,
            ],
            groups,
        )
    }

    /// Records the backward of [`Self::record_forward`] from `grad_y` = dL/dy, given the same `x`,
    /// the forward's output `y` and activation. Writes dL/dx (added to `grad_x` when
    /// `accumulate_x`), dL/dgamma and dL/dbeta (overwritten), and, when the forward had a
    /// residual, dL/dresidual = dL/d(pre-activation sum) into `grad_residual.0` (added when
    /// `grad_residual.1`). Train mode differentiates through the batch statistics the forward
    /// saved; frozen mode treats the running statistics as constants.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward(
        &self,
        rec: &mut Recorder,
        mode: BnMode,
        x: &Tensor,
        y: &Tensor,
        act: Activation,
        grad_y: &Tensor,
        grad_x: &Tensor,
        accumulate_x: bool,
        grad_gamma: &Tensor,
        grad_beta: &Tensor,
        grad_residual: Option<(&Tensor, bool)>,
    ) -> Result<()> {
        let s = x.shape();
        self.check_input(s, mode)?;
        Self::same("y", y, s)?;
        Self::same("grad_y", grad_y, s)?;
        Self::same("grad_x", grad_x, s)?;
        if let Some((r, _)) = grad_residual {
            Self::same("grad_residual", r, s)?;
        }
        let pshape = Shape::new(1, self.channels, 1, 1);
        for (name, t) in [("grad_gamma", grad_gamma), ("grad_beta", grad_beta)] {
            if t.shape().len() != self.channels {
                return Err(Error::shape(
                    OP,
                    format!("{name} {} should be {pshape}", t.shape()),
                ));
            }
        }
        let (mut params, groups, groups_r, wg) = self.params(rec, s, mode);
        params.accumulate_x = accumulate_x as u32;
        params.accumulate_res = grad_residual.is_some_and(|r| r.1) as u32;
        let (stats, stat2) = self.stats(mode);
        let ctx = rec.ctx();
        let parts = s.c * s.n * params.segs as usize;
        let partials = Tensor::empty(ctx, Shape::flat(2 * parts), "bn grad partials")?;
        let coef = Tensor::empty(ctx, Shape::flat(3 * s.c), "bn grad coefficients")?;
        let act = act_code(act);
        let spec = ShaderSpec::new(
            SHADER,
            "bn_grad_partial",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
            ],
        )
        .with_constant("WG", wg)
        .with_constant("ACT", act)
        .with_constant("RESIDUAL", grad_residual.is_some() as u32)
        .with_constant("V4", v4(s));
        rec.dispatch(
            &spec,
            &params,
            &[
                x,
                y,
                grad_y,
                stats,
                stat2,
                &partials,
                grad_residual.map_or(&self.dummy, |r| r.0),
            ],
            groups_r,
        )?;
        let spec = ShaderSpec::new(
            SHADER,
            "bn_grad_finalize",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
                Access::ReadWrite,
            ],
        );
        rec.dispatch(
            &spec,
            &params,
            &[&partials, &self.gamma, stat2, grad_gamma, grad_beta, &coef],
            [s.c.div_ceil(64) as u32, 1, 1],
        )?;
        let spec = ShaderSpec::new(
            SHADER,
            "bn_grad_input",
            &[
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::Read,
                Access::ReadWrite,
            ],
        )
        .with_constant("ACT", act)
        .with_constant("V4", v4(s));
        rec.dispatch(
            &spec,
            &params,
            &[x, y, grad_y, stats, stat2, &coef, grad_x],
            groups,
        )
    }
}

// ---------------------------------------------------------------------------------------------
// CPU references (f64)

/// What the f64 forward computes.
#[derive(Clone, Debug)]
pub struct BnForwardRef {
    pub y: Vec<f64>,
    /// Mean and inverse std used to normalise (batch ones in train mode, running ones frozen).
    pub mean: Vec<f64>,
    pub invstd: Vec<f64>,
    /// Running statistics after the forward (unchanged in frozen mode).
    pub running_mean: Vec<f64>,
    pub running_var: Vec<f64>,
}

/// Gradients from the f64 backward.
#[derive(Clone, Debug)]
pub struct BnBackwardRef {
    pub grad_x: Vec<f64>,
    pub grad_gamma: Vec<f64>,
    pub grad_beta: Vec<f64>,
    /// dL/d(pre-activation) = dL/dresidual.
    pub grad_residual: Vec<f64>,
}

fn index(s: Shape, n: usize, c: usize, p: usize) -> usize {
    (n * s.c + c) * s.plane() + p
}

/// CPU forward in f64 (PyTorch `BatchNorm2d` + residual + activation), in either mode: the one
/// batch-norm reference, also that of the inference op (`ops::batch_norm`, frozen mode).
///
/// # Panics
/// If a slice's length does not match `shape`.
#[allow(clippy::too_many_arguments)]
pub fn batch_norm_ref(
    shape: Shape,
    mode: BnMode,
    x: &[f64],
    gamma: &[f64],
    beta: &[f64],
    running_mean: &[f64],
    running_var: &[f64],
    eps: f64,
    residual: Option<&[f64]>,
    act: Activation,
) -> BnForwardRef {
    let (c_n, m) = (shape.c, shape.n * shape.plane());
    assert_eq!(x.len(), shape.len(), "batch_norm_ref: x vs {shape}");
    for v in [gamma, beta, running_mean, running_var] {
        assert_eq!(v.len(), c_n, "batch_norm_ref: per-channel length");
    }
    let mom = BN_MOMENTUM as f64;
    let mut mean = running_mean.to_vec();
    let mut invstd: Vec<f64> = running_var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
    let mut rm = running_mean.to_vec();
    let mut rv = running_var.to_vec();
    if mode == BnMode::Train {
        for c in 0..c_n {
            let vals = || (0..shape.n).flat_map(move |n| (0..shape.plane()).map(move |p| (n, p)));
            let mu = vals().map(|(n, p)| x[index(shape, n, c, p)]).sum::<f64>() / m as f64;
            let var = vals()
                .map(|(n, p)| (x[index(shape, n, c, p)] - mu).powi(2))
                .sum::<f64>()
                / m as f64;
            mean[c] = mu;
            invstd[c] = 1.0 / (var + eps).sqrt();
            rm[c] = (1.0 - mom) * rm[c] + mom * mu;
            rv[c] = (1.0 - mom) * rv[c] + mom * var * m as f64 / (m as f64 - 1.0);
        }
    }
    let mut y = vec![0.0; shape.len()];
    for n in 0..shape.n {
        for c in 0..c_n {
            for p in 0..shape.plane() {
                let i = index(shape, n, c, p);
                let mut v = (x[i] - mean[c]) * invstd[c] * gamma[c] + beta[c];
                if let Some(r) = residual {
                    v += r[i];
                }
                y[i] = activation_value(act, v);
            }
        }
    }
    BnForwardRef {
        y,
        mean,
        invstd,
        running_mean: rm,
        running_var: rv,
    }
}

/// CPU backward in f64, from the forward's `mean` / `invstd` (see [`BnForwardRef`]) and output
/// `y`. Train mode: `dx = γ·σ⁻¹·(dz − mean(dz) − x̂·mean(dz·x̂))`; frozen: `dx = γ·σ⁻¹·dz`.
#[allow(clippy::too_many_arguments)]
pub fn batch_norm_backward_ref(
    shape: Shape,
    mode: BnMode,
    x: &[f64],
    gamma: &[f64],
    mean: &[f64],
    invstd: &[f64],
    y: &[f64],
    act: Activation,
    grad_y: &[f64],
) -> BnBackwardRef {
    let (c_n, m) = (shape.c, (shape.n * shape.plane()) as f64);
    let dz: Vec<f64> = y
        .iter()
        .zip(grad_y)
        .map(|(&y, &g)| g * activation_grad_from_output(act, y))
        .collect();
    let mut gg = vec![0.0; c_n];
    let mut gb = vec![0.0; c_n];
    for n in 0..shape.n {
        for c in 0..c_n {
            for p in 0..shape.plane() {
                let i = index(shape, n, c, p);
                gb[c] += dz[i];
                gg[c] += dz[i] * (x[i] - mean[c]) * invstd[c];
            }
        }
    }
    let mut gx = vec![0.0; shape.len()];
    for n in 0..shape.n {
        for c in 0..c_n {
            let k = gamma[c] * invstd[c];
            for p in 0..shape.plane() {
                let i = index(shape, n, c, p);
                gx[i] = match mode {
                    BnMode::Frozen => k * dz[i],
                    BnMode::Train => {
                        let xh = (x[i] - mean[c]) * invstd[c];
                        k * (dz[i] - gb[c] / m - xh * gg[c] / m)
                    }
                };
            }
        }
    }
    BnBackwardRef {
        grad_x: gx,
        grad_gamma: gg,
        grad_beta: gb,
        grad_residual: dz,
    }
}

/// One gradient-check case's inputs.
struct Case {
    shape: Shape,
    x: Vec<f64>,
    gamma: Vec<f64>,
    beta: Vec<f64>,
    rm: Vec<f64>,
    rv: Vec<f64>,
    res: Option<Vec<f64>>,
    w: Vec<f64>,
}

fn uniform(len: usize, lo: f32, hi: f32, rng: &mut Rng) -> Vec<f64> {
    to_f64(&(0..len).map(|_| rng.uniform(lo, hi)).collect::<Vec<_>>())
}

/// Draws a case whose pre-activation values stay at least 1e-3 from 0 (the ReLU kink), so
/// central finite differences with h = 1e-6 are valid; all values are f32-representable.
fn draw_case(shape: Shape, mode: BnMode, residual: bool, act: Activation, rng: &mut Rng) -> Case {
    let c = shape.c;
    loop {
        let mut x = uniform(shape.len(), -1.0, 1.0, rng);
        // Channel offsets and scales, so the statistics are not trivial.
        for (i, v) in x.iter_mut().enumerate() {
            let ch = (i / shape.plane()) % c;
            *v = (*v * (1.0 + ch as f64 * 0.5) + ch as f64 * 0.7) as f32 as f64;
        }
        let case = Case {
            shape,
            gamma: uniform(c, 0.5, 1.5, rng),
            beta: uniform(c, -0.5, 0.5, rng),
            rm: uniform(c, -0.3, 1.5, rng),
            rv: uniform(c, 0.5, 2.0, rng),
            res: residual.then(|| uniform(shape.len(), -1.0, 1.0, rng)),
            w: uniform(shape.len(), -1.0, 1.0, rng),
            x,
        };
        if act != Activation::Relu {
            return case;
        }
        let pre = forward(
            &case,
            mode,
            Activation::None,
            &case.x,
            &case.gamma,
            &case.beta,
            case.res.as_deref(),
        );
        if pre.y.iter().all(|v| v.abs() >= 1e-3) {
            return case;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn forward(
    case: &Case,
    mode: BnMode,
    act: Activation,
    x: &[f64],
    gamma: &[f64],
    beta: &[f64],
    res: Option<&[f64]>,
) -> BnForwardRef {
    batch_norm_ref(
        case.shape,
        mode,
        x,
        gamma,
        beta,
        &case.rm,
        &case.rv,
        BN_EPS as f64,
        res,
        act,
    )
}

/// GPU outputs of one forward + backward: y, grad_x, grad_gamma, grad_beta, grad_residual,
/// running_mean, running_var.
struct GpuRun {
    y: Vec<f32>,
    pub grad_x: Vec<f32>,
    pub grad_gamma: Vec<f32>,
    pub grad_beta: Vec<f32>,
    pub grad_residual: Option<Vec<f32>>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
}

fn run_gpu(ctx: &GpuContext, case: &Case, mode: BnMode, act: Activation) -> Result<GpuRun> {
    let s = case.shape;
    let bn = BatchNormTrain::new(
        ctx,
        &to_f32(&case.gamma),
        &to_f32(&case.beta),
        &to_f32(&case.rm),
        &to_f32(&case.rv),
    )?;
    let x = Tensor::from_data(ctx, s, &to_f32(&case.x), "gradcheck x")?;
    let res = match &case.res {
        Some(r) => Some(Tensor::from_data(ctx, s, &to_f32(r), "gradcheck residual")?),
        None => None,
    };
    let gy = Tensor::from_data(ctx, s, &to_f32(&case.w), "gradcheck grad_y")?;
    let nan = |shape| Tensor::filled(ctx, shape, f32::NAN, "gradcheck output");
    let y = nan(s)?;
    let gx = nan(s)?;
    let pshape = Shape::new(1, s.c, 1, 1);
    let gg = nan(pshape)?;
    let gb = nan(pshape)?;
    let gr = nan(s)?;
    let mut rec = Recorder::new(ctx);
    bn.record_forward(&mut rec, mode, &x, res.as_ref(), act, &y)?;
    bn.record_backward(
        &mut rec,
        mode,
        &x,
        &y,
        act,
        &gy,
        &gx,
        false,
        &gg,
        &gb,
        res.as_ref().map(|_| (&gr, false)),
    )?;
    rec.run()?;
    let mut v = download_many(
        ctx,
        &[&y, &gx, &gg, &gb, &gr, &bn.running_mean, &bn.running_var],
    )?
    .into_iter();
    let mut next = || v.next().unwrap_or_default();
    Ok(GpuRun {
        y: next(),
        grad_x: next(),
        grad_gamma: next(),
        grad_beta: next(),
        grad_residual: {
            let r = next();
            case.res.as_ref().map(|_| r)
        },
        running_mean: next(),
        running_var: next(),
    })
}

/// Gradient checks: train mode with and without residual, with None and Relu, and frozen mode;
/// gradients for x, gamma, beta and residual, CPU vs FD and GPU vs CPU (plus the GPU forward and
/// running statistics vs the CPU).
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let shape = Shape::new(2, 3, 5, 4);
    let h = 1e-6;
    let mut rows = Vec::new();
    for mode in [BnMode::Train, BnMode::Frozen] {
        for residual in [false, true] {
            for act in [Activation::None, Activation::Relu] {
                let case = draw_case(shape, mode, residual, act, rng);
                let name = format!(
                    "batch_norm {mode:?}{} {act:?}",
                    if residual { " +res" } else { "" }
                );
                let sh = shape.to_string();
                let res = case.res.as_deref();
                let fwd = forward(&case, mode, act, &case.x, &case.gamma, &case.beta, res);
                let bwd = batch_norm_backward_ref(
                    shape,
                    mode,
                    &case.x,
                    &case.gamma,
                    &fwd.mean,
                    &fwd.invstd,
                    &fwd.y,
                    act,
                    &case.w,
                );
                let loss = |x: &[f64], g: &[f64], b: &[f64], r: Option<&[f64]>| {
                    dot(&case.w, &forward(&case, mode, act, x, g, b, r).y)
                };
                let fd_x =
                    finite_differences(|x| loss(x, &case.gamma, &case.beta, res), &case.x, h);
                let fd_g =
                    finite_differences(|g| loss(&case.x, g, &case.beta, res), &case.gamma, h);
                let fd_b =
                    finite_differences(|b| loss(&case.x, &case.gamma, b, res), &case.beta, h);
                rows.push(GradCheckRow::cpu(
                    format!("{name} / d_x"),
                    &sh,
                    &bwd.grad_x,
                    &fd_x,
                ));
                rows.push(GradCheckRow::cpu(
                    format!("{name} / d_gamma"),
                    &sh,
                    &bwd.grad_gamma,
                    &fd_g,
                ));
                rows.push(GradCheckRow::cpu(
                    format!("{name} / d_beta"),
                    &sh,
                    &bwd.grad_beta,
                    &fd_b,
                ));
                if let Some(r) = res {
                    let fd_r = finite_differences(
                        |r| loss(&case.x, &case.gamma, &case.beta, Some(r)),
                        r,
                        h,
                    );
                    rows.push(GradCheckRow::cpu(
                        format!("{name} / d_residual"),
                        &sh,
                        &bwd.grad_residual,
                        &fd_r,
                    ));
                }
                let gpu = run_gpu(ctx, &case, mode, act)?;
                rows.push(GradCheckRow::gpu(
                    format!("{name} / forward y"),
                    &sh,
                    &gpu.y,
                    &fwd.y,
                ));
                rows.push(GradCheckRow::gpu(
                    format!("{name} / running_mean"),
                    &sh,
                    &gpu.running_mean,
                    &fwd.running_mean,
                ));
                rows.push(GradCheckRow::gpu(
                    format!("{name} / running_var"),
                    &sh,
                    &gpu.running_var,
                    &fwd.running_var,
                ));
                rows.push(GradCheckRow::gpu(
                    format!("{name} / d_x"),
                    &sh,
                    &gpu.grad_x,
                    &bwd.grad_x,
                ));
                rows.push(GradCheckRow::gpu(
                    format!("{name} / d_gamma"),
                    &sh,
                    &gpu.grad_gamma,
                    &bwd.grad_gamma,
                ));
                rows.push(GradCheckRow::gpu(
                    format!("{name} / d_beta"),
                    &sh,
                    &gpu.grad_beta,
                    &bwd.grad_beta,
                ));
                if let Some(g) = &gpu.grad_residual {
                    rows.push(GradCheckRow::gpu(
                        format!("{name} / d_residual"),
                        &sh,
                        g,
                        &bwd.grad_residual,
                    ));
                }
            }
        }
    }
    Ok(rows)
}
