//! Adam / AdamW on the GPU, an EMA of the weights, the learning-rate schedule, and an f64 CPU
//! reference.
//!
//! The update is PyTorch's `torch.optim.AdamW` (with `weight_decay = 0` it is `Adam`), for step
//! t = 1, 2, … with gradient g:
//! ```text
//! w ← w·(1 − lr·wd)                                   (decoupled weight decay)
//! m ← β1·m + (1 − β1)·g,   v ← β2·v + (1 − β2)·g²
//! w ← w − (lr / (1 − β1^t)) · m / (√v / √(1 − β2^t) + ε)
//! ema ← d·ema + (1 − d)·w                              (when an EMA decay d is given)
//! ```
//! m and v start at 0, the EMA at the parameter's value when [`Adam::new`] runs. Tensors that
//! the step changes without a gradient (batch norm's running statistics) can be tracked by the
//! same average ([`Adam::track`]): averaged weights evaluated with the raw weights' statistics
//! would normalise with statistics of other weights. Weight decay
//! applies to every registered tensor (register the tensors to decay in their own `Adam` if some
//! should not be).
//!
//! The training step is recorded once and replayed, so its uniforms are fixed: β1, β2, ε and wd
//! live there, while what changes per step — lr, the bias corrections 1 − β1^t and 1 − β2^t
//! (computed in f64 on the host) and the EMA decay — sit in a 4-float storage buffer that
//! [`Adam::set_step`] rewrites (`queue.write_buffer`, ordered before the next submission). One
//! dispatch per parameter tensor, one invocation per element, or per 4 elements with vec4 loads
//! when the length is a multiple of 4 (fewer loads, which lavapipe pays per lane): deterministic.

use crate::cpu::HostTensor;
use crate::error::{Error, Result};
use crate::gpu::{download_many, grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "optim.wgsl";
const WORKGROUP: u32 = 256;

/// Adam's hyper-parameters; `weight_decay` > 0 makes it AdamW (decoupled).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

impl AdamConfig {
    pub fn validate(&self) -> Result<()> {
        let ok = self.lr.is_finite()
            && self.lr >= 0.0
            && (0.0..1.0).contains(&self.beta1)
            && (0.0..1.0).contains(&self.beta2)
            && self.eps.is_finite()
            && self.eps > 0.0
            && self.weight_decay.is_finite()
            && self.weight_decay >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidArgument(format!(
                "adam: {self:?} (needs lr ≥ 0, β in [0, 1), ε > 0, weight decay ≥ 0)"
            )))
        }
    }

    /// (1 − β1^t, 1 − β2^t) in f64 for step t ≥ 1.
    pub fn bias_corrections(&self, step: u64) -> (f64, f64) {
        let t = step as f64;
        (
            1.0 - (self.beta1 as f64).powf(t),
            1.0 - (self.beta2 as f64).powf(t),
        )
    }
}

crate::uniform_struct! {
    struct Params {
        len: u32,
        row: u32,
        beta1: f32,
        beta2: f32,
        eps: f32,
        weight_decay: f32,
        _pad: [u32; 2],
    }
}

struct Slot {
    name: String,
    param: Tensor,
    grad: Tensor,
    m: Tensor,
    v: Tensor,
    ema: Option<Tensor>,
}

/// A tensor averaged with the parameters but not optimised.
struct Tracked {
    name: String,
    value: Tensor,
    ema: Tensor,
}

/// Adam over a set of named parameter tensors: owns m and v for each, the hyper buffer and the
/// optional EMA copies.
pub struct Adam {
    pub config: AdamConfig,
    pub ema_decay: Option<f32>,
    slots: Vec<Slot>,
    tracked: Vec<Tracked>,
    /// (lr, 1 − β1^t, 1 − β2^t, EMA decay).
    hyper: Tensor,
}

const M_SUFFIX: &str = ".adam_m";
const V_SUFFIX: &str = ".adam_v";
const EMA_SUFFIX: &str = ".ema";

/// A copy of `src` in a new buffer (one GPU copy).
fn duplicate(ctx: &GpuContext, src: &Tensor, label: &str) -> Result<Tensor> {
    let dst = Tensor::empty(ctx, src.shape(), label)?;
    ctx.scoped("copying a tensor", || {
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        encoder.copy_buffer_to_buffer(src.buffer(), 0, dst.buffer(), 0, src.shape().bytes());
        ctx.queue.submit([encoder.finish()]);
        Ok(())
    })?;
    Ok(dst)
}

impl Adam {
    /// Registers `(name, parameter, gradient)` triples; m and v start at 0 and the EMA (with
    /// `ema_decay` d in [0, 1]) at the parameters' current values. The hyper buffer is set for
    /// step 1 at `config.lr` until [`Adam::set_step`] is called.
    pub fn new(
        ctx: &GpuContext,
        config: AdamConfig,
        params: &[(String, Tensor, Tensor)],
        ema_decay: Option<f32>,
    ) -> Result<Self> {
        config.validate()?;
        if let Some(d) = ema_decay {
            if !(0.0..=1.0).contains(&d) {
                return Err(Error::InvalidArgument(format!(
                    "adam: EMA decay {d} is not in [0, 1]"
                )));
            }
        }
        let mut slots: Vec<Slot> = Vec::with_capacity(params.len());
        for (name, param, grad) in params {
            if param.shape().len() != grad.shape().len() {
                return Err(Error::shape(
                    "adam",
                    format!(
                        "{name}: parameter {} and gradient {} differ in size",
                        param.shape(),
                        grad.shape()
                    ),
                ));
            }
            if param.same_buffer(grad) {
                return Err(Error::InvalidArgument(format!(
                    "adam: {name}: the gradient is the parameter's own buffer"
                )));
            }
            if let Some(other) = slots
                .iter()
                .find(|s| &s.name == name || s.param.same_buffer(param))
            {
                return Err(Error::InvalidArgument(format!(
                    "adam: {name} registered twice (already as {})",
                    other.name
                )));
            }
            let shape = param.shape();
            let zeros = |what: &str| Tensor::filled(ctx, shape, 0.0, &format!("{name} {what}"));
            let ema = match ema_decay {
                Some(_) => Some(duplicate(ctx, param, &format!("{name} ema"))?),
                None => None,
            };
            slots.push(Slot {
                name: name.clone(),
                param: param.clone(),
                grad: grad.clone(),
                m: zeros("adam m")?,
                v: zeros("adam v")?,
                ema,
            });
        }
        let adam = Self {
            config,
            ema_decay,
            slots,
            tracked: Vec::new(),
            hyper: Tensor::filled(ctx, Shape::flat(4), 0.0, "adam hyper")?,
        };
        adam.set_step(ctx, 1, config.lr)?;
        Ok(adam)
    }

    /// The registered names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.slots.iter().map(|s| s.name.as_str())
    }

    /// Keeps an EMA, with the parameters' decay, of each `(name, tensor)`: tensors the step
    /// changes without a gradient, such as batch norm's running statistics. Each average starts
    /// at the tensor's current value and is updated after the parameters in [`Self::record_step`];
    /// [`Self::ema`] and the state hold it as for a parameter. Needs an EMA decay.
    pub fn track(&mut self, ctx: &GpuContext, tensors: &[(String, Tensor)]) -> Result<()> {
        if self.ema_decay.is_none() {
            return Err(Error::InvalidArgument(
                "adam: tracking a tensor needs an EMA decay".into(),
            ));
        }
        // Check every tensor before tracking any.
        for (i, (name, value)) in tensors.iter().enumerate() {
            let taken = self
                .slots
                .iter()
                .any(|s| &s.name == name || s.param.same_buffer(value))
                || self
                    .tracked
                    .iter()
                    .any(|t| &t.name == name || t.value.same_buffer(value))
                || tensors[..i]
                    .iter()
                    .any(|(n, v)| n == name || v.same_buffer(value));
            if taken {
                return Err(Error::InvalidArgument(format!(
                    "adam: {name} is already registered or tracked"
                )));
            }
        }
        for (name, value) in tensors {
            self.tracked.push(Tracked {
                name: name.clone(),
                value: value.clone(),
                ema: duplicate(ctx, value, &format!("{name} ema"))?,
            });
        }
        Ok(())
    }

    /// The tracked names, in order.
    pub fn tracked_names(&self) -> impl Iterator<Item = &str> {
        self.tracked.iter().map(|t| t.name.as_str())
    }

    /// The uniform and grid of a dispatch over a tensor of `elements` values, and whether it
    /// takes the vec4 entry (lengths that are a multiple of 4).
    fn launch(&self, elements: usize) -> (Params, [u32; 3], bool) {
        let c = self.config;
        let vec4 = elements % 4 == 0;
        let len = if vec4 { elements / 4 } else { elements };
        let groups = grid_1d(len, WORKGROUP);
        let params = Params {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            beta1: c.beta1,
            beta2: c.beta2,
            eps: c.eps,
            weight_decay: c.weight_decay,
            _pad: [0; 2],
        };
        (params, groups, vec4)
    }

    /// Records one update of every parameter from its gradient (and the EMA), one dispatch each.
    pub fn record_step(&self, rec: &mut Recorder) -> Result<()> {
        for s in &self.slots {
            let (params, groups, vec4) = self.launch(s.param.shape().len());
            let mut access = vec![
                Access::Read,
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
                Access::ReadWrite,
            ];
            let mut buffers = vec![&self.hyper, &s.grad, &s.param, &s.m, &s.v];
            let entry = match (&s.ema, vec4) {
                (Some(e), v) => {
                    access.push(Access::ReadWrite);
                    buffers.push(e);
                    if v {
                        "adam_step_ema_vec4"
                    } else {
                        "adam_step_ema"
                    }
                }
                (None, true) => "adam_step_vec4",
                (None, false) => "adam_step",
            };
            let spec = ShaderSpec::new(SHADER, entry, &access);
            rec.dispatch(&spec, &params, &buffers, groups)?;
        }
        for t in &self.tracked {
            let (params, groups, vec4) = self.launch(t.value.shape().len());
            let entry = if vec4 { "ema_track_vec4" } else { "ema_track" };
            let access = [Access::Read, Access::Read, Access::ReadWrite];
            let spec = ShaderSpec::new(SHADER, entry, &access);
            rec.dispatch(&spec, &params, &[&self.hyper, &t.value, &t.ema], groups)?;
        }
        Ok(())
    }

    /// The hyper buffer's contents for step `step` (1-based) at learning rate `lr`.
    pub fn hyper_values(&self, step: u64, lr: f32) -> [f32; 4] {
        let (bc1, bc2) = self.config.bias_corrections(step);
        [lr, bc1 as f32, bc2 as f32, self.ema_decay.unwrap_or(0.0)]
    }

    /// Writes the hyper buffer for step `step` (1-based) at learning rate `lr`; call before
    /// submitting the recorded step.
    pub fn set_step(&self, ctx: &GpuContext, step: u64, lr: f32) -> Result<()> {
        if step == 0 {
            return Err(Error::InvalidArgument(
                "adam: steps count from 1 (bias correction 1 − β^0 = 0)".into(),
            ));
        }
        if !lr.is_finite() || lr < 0.0 {
            return Err(Error::InvalidArgument(format!(
                "adam: learning rate {lr} at step {step}"
            )));
        }
        self.hyper.upload(ctx, &self.hyper_values(step, lr))
    }

    /// The EMA copy of parameter or tracked tensor `name`, when an EMA decay was given.
    pub fn ema(&self, name: &str) -> Option<&Tensor> {
        self.slots
            .iter()
            .find(|s| s.name == name)
            .and_then(|s| s.ema.as_ref())
            .or_else(|| self.tracked.iter().find(|t| t.name == name).map(|t| &t.ema))
    }

    fn state_tensors(&self) -> Vec<(String, &Tensor)> {
        let mut out = Vec::new();
        for s in &self.slots {
            out.push((format!("{}{M_SUFFIX}", s.name), &s.m));
            out.push((format!("{}{V_SUFFIX}", s.name), &s.v));
            if let Some(e) = &s.ema {
                out.push((format!("{}{EMA_SUFFIX}", s.name), e));
            }
        }
        for t in &self.tracked {
            out.push((format!("{}{EMA_SUFFIX}", t.name), &t.ema));
        }
        out
    }

    /// The state as named host tensors (`<name>.adam_m`, `<name>.adam_v`, and `<name>.ema` with
    /// an EMA), in the parameters' shapes, read back in one go. The step count is the caller's.
    pub fn state(&self, ctx: &GpuContext) -> Result<Vec<(String, HostTensor)>> {
        let named = self.state_tensors();
        let tensors: Vec<&Tensor> = named.iter().map(|(_, t)| *t).collect();
        let data = download_many(ctx, &tensors)?;
        Ok(named
            .into_iter()
            .zip(data)
            .map(|((name, t), d)| (name, HostTensor::new(t.shape(), d)))
            .collect())
    }

    /// Restores [`Adam::state`]. Every entry this optimiser owns must be there with its shape,
    /// except the average of a tracked tensor, which restarts from the tensor's value when
    /// absent (a state from before it was tracked; restore the tensor first); entries with the
    /// `.adam_m` / `.adam_v` / `.ema` suffix that name no registered parameter or tracked
    /// tensor are an error, other entries are ignored (a checkpoint may hold more).
    pub fn load_state(&self, ctx: &GpuContext, state: &[(String, HostTensor)]) -> Result<()> {
        let named = self.state_tensors();
        for (name, _) in state {
            let ours = [M_SUFFIX, V_SUFFIX, EMA_SUFFIX]
                .iter()
                .any(|suffix| name.ends_with(suffix));
            if ours && !named.iter().any(|(n, _)| n == name) {
                return Err(Error::InvalidArgument(format!(
                    "adam state: {name} belongs to no registered parameter{}",
                    if name.ends_with(EMA_SUFFIX) && self.ema_decay.is_none() {
                        " (this optimiser keeps no EMA)"
                    } else {
                        ""
                    }
                )));
            }
        }
        // Check everything before writing anything.
        let mut writes = Vec::with_capacity(named.len());
        let mut restarts = Vec::new();
        for (name, t) in &named {
            let Some(host) = state.iter().find(|(n, _)| n == name).map(|(_, h)| h) else {
                // A state written before this tensor was tracked: its average starts again
                // from the tensor's (already restored) value.
                match self
                    .tracked
                    .iter()
                    .find(|k| format!("{}{EMA_SUFFIX}", k.name) == *name)
                {
                    Some(k) => {
                        restarts.push(k);
                        continue;
                    }
                    None => {
                        return Err(Error::InvalidArgument(format!(
                            "adam state: {name} is missing"
                        )))
                    }
                }
            };
            if host.shape.len() != t.shape().len() || host.data.len() != t.shape().len() {
                return Err(Error::shape(
                    "adam state",
                    format!("{name} is {}, the parameter {}", host.shape, t.shape()),
                ));
            }
            writes.push((*t, host));
        }
        for (t, host) in writes {
            t.upload(ctx, &host.data)?;
        }
        if !restarts.is_empty() {
            ctx.scoped("restarting tracked averages", || {
                let mut encoder =
                    ctx.device
                        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                            label: Some("restart tracked averages"),
                        });
                for k in &restarts {
                    let bytes = k.value.shape().bytes();
                    encoder.copy_buffer_to_buffer(k.value.buffer(), 0, k.ema.buffer(), 0, bytes);
                }
                ctx.queue.submit([encoder.finish()]);
                Ok(())
            })?;
        }
        Ok(())
    }
}

/// The learning rate at step `step` (1-based, as [`Adam::set_step`]): linear warm-up from
/// base/warmup at step 1 to `base` at step `warmup`, then a half cosine from `base` to `min`
/// reached at step `total` and kept after it.
pub fn cosine_lr(step: u64, total: u64, warmup: u64, base: f32, min: f32) -> f32 {
    if warmup > 0 && step <= warmup {
        return (base as f64 * step as f64 / warmup as f64) as f32;
    }
    let span = total.saturating_sub(warmup);
    if span == 0 || step >= total {
        return min;
    }
    let p = (step - warmup) as f64 / span as f64;
    let c = 0.5 * (1.0 + (std::f64::consts::PI * p).cos());
    (min as f64 + (base as f64 - min as f64) * c) as f32
}

/// One Adam/AdamW step in f64 (the reference of the shader): `ema` is (values, decay).
#[allow(clippy::too_many_arguments)]
pub fn adam_step_ref(
    config: &AdamConfig,
    step: u64,
    lr: f64,
    param: &mut [f64],
    grad: &[f64],
    m: &mut [f64],
    v: &mut [f64],
    ema: Option<(&mut [f64], f64)>,
) {
    let (b1, b2) = (config.beta1 as f64, config.beta2 as f64);
    let (eps, wd) = (config.eps as f64, config.weight_decay as f64);
    let (bc1, bc2) = config.bias_corrections(step);
    for i in 0..param.len() {
        let g = grad[i];
        m[i] = b1 * m[i] + (1.0 - b1) * g;
        v[i] = b2 * v[i] + (1.0 - b2) * g * g;
        let denom = v[i].sqrt() / bc2.sqrt() + eps;
        param[i] = param[i] * (1.0 - lr * wd) - (lr / bc1) * (m[i] / denom);
    }
    if let Some((e, d)) = ema {
        for (e, w) in e.iter_mut().zip(param.iter()) {
            *e = d * *e + (1.0 - d) * w;
        }
    }
}
