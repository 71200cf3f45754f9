//! The whole network on the CPU in f64, forward and backward, composed from the ops' references.
//!
//! It shares no code with the GPU path beyond the references themselves, each of which its op's
//! gradient check holds against finite differences: batch norm is its own step (not folded),
//! activations and residuals separate, the decoder's concatenation is the conv's list of inputs.
//! [`forward`] is the inference network (batch norm on running statistics), which a test checks
//! the GPU forward against without PyTorch. In training mode the same layers, recorded on a
//! [`Tape`], give every parameter's gradient ([`CpuNet::backward`]), at the f64 forward or, on a
//! [`Tape::pinned`] to the GPU's activations, at the GPU's: the oracle the whole-network gradient
//! check (`train::netcheck`) holds the GPU backward to.
//!
//! The layout follows `model::network` and `train::net`: [`CpuNet::affine`] is the encoder, the
//! laterals and AffineNet (I^0..I^4), [`CpuNet::sr`] is SRNet; the tape's nodes are those of
//! `train::net`'s tape, and the backward walks them in reverse, summing the gradients of tensors
//! read more than once.

use std::collections::BTreeMap;

use crate::cpu::HostTensor;
use crate::error::{Error, Result};
use crate::gpu::Shape;
use crate::model::network::Outputs;
use crate::model::weights::Weights;
use crate::ops::activation_grad::{activation_backward_ref, activation_ref};
use crate::ops::batch_norm_train::{batch_norm_backward_ref, batch_norm_ref, BnMode, BN_EPS};
use crate::ops::conv2d::{conv2d_ref, Activation, Conv2dDesc, MAX_INPUTS};
use crate::ops::conv2d_grad::conv2d_backward_ref;
use crate::ops::grid_sample::grid_sample_uv_ref;
use crate::ops::grid_sample_grad::grid_sample_uv_backward_ref;
use crate::ops::pool::{max_pool2d_output, max_pool2d_ref};
use crate::ops::pool_grad::max_pool2d_backward_ref;
use crate::ops::upsample::{upsample_bilinear2x_output, upsample_bilinear2x_ref};
use crate::ops::upsample_grad::upsample_bilinear2x_backward_ref;

/// A handle to a tensor of a [`Tape`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Act(usize);

/// One recorded layer; what its backward needs.
enum Node {
    /// `out = act(conv(concat(inputs)) + bias)`.
    Conv {
        layer: String,
        desc: Conv2dDesc,
        inputs: Vec<Act>,
        out: Act,
        act: Activation,
    },
    /// `y = act(bn(x) (+ residual))`, with the statistics the forward normalised by.
    Bn {
        layer: String,
        x: Act,
        residual: Option<Act>,
        act: Activation,
        y: Act,
        mean: Vec<f64>,
        invstd: Vec<f64>,
    },
    MaxPool {
        x: Act,
        y: Act,
    },
    Upsample {
        x: Act,
        y: Act,
    },
    GridSample {
        features: Act,
        uv: Act,
        y: Act,
    },
    /// `y = a + b` (SRNet's residual).
    Add {
        a: Act,
        b: Act,
        y: Act,
    },
}

/// A forward in f64: every tensor it computed, and the nodes that computed them.
pub struct Tape {
    shapes: Vec<Shape>,
    values: Vec<Vec<f64>>,
    /// Whether a tensor depends on parameters (graph inputs do not).
    needs_grad: Vec<bool>,
    nodes: Vec<Node>,
    bn_mode: BnMode,
    /// Values that replace what the nodes compute, tensor by tensor (see [`Tape::pinned`]).
    pinned: Option<Vec<(Shape, Vec<f64>)>>,
}

impl Tape {
    /// An empty tape whose batch norms run in `bn_mode`.
    pub fn new(bn_mode: BnMode) -> Self {
        Self {
            shapes: Vec::new(),
            values: Vec::new(),
            needs_grad: Vec::new(),
            nodes: Vec::new(),
            bn_mode,
            pinned: None,
        }
    }

    /// A tape whose tensors take the given values, in the order the forward creates them,
    /// instead of what its nodes compute: the forward of another implementation (the GPU's),
    /// so that the backward is evaluated at exactly that point. Every decision the backward
    /// takes from the forward's values (which ReLU passes, which max-pool input wins, which
    /// texels a sample reads) is then the same on both sides, and the gradients differ only by
    /// rounding. A value whose shape differs from the node's is an error.
    pub fn pinned(bn_mode: BnMode, values: Vec<(Shape, Vec<f64>)>) -> Self {
        Self {
            pinned: Some(values),
            ..Self::new(bn_mode)
        }
    }

    /// Registers a graph input (no gradient).
    pub fn input(&mut self, shape: Shape, data: Vec<f64>) -> Result<Act> {
        if data.len() != shape.len() {
            return Err(Error::shape(
                "reference",
                format!("input of {} values for {shape}", data.len()),
            ));
        }
        self.push(shape, data, false)
    }

    fn push(&mut self, shape: Shape, data: Vec<f64>, needs_grad: bool) -> Result<Act> {
        let at = self.values.len();
        let data = match &mut self.pinned {
            None => data,
            Some(pins) => {
                let (s, v) = pins.get_mut(at).ok_or_else(|| {
                    Error::InvalidArgument(format!("reference: no pinned value for tensor {at}"))
                })?;
                if *s != shape || v.len() != shape.len() {
                    return Err(Error::shape(
                        "reference",
                        format!("tensor {at} is {shape}, its pinned value {s}"),
                    ));
                }
                std::mem::take(v)
            }
        };
        self.shapes.push(shape);
        self.values.push(data);
        self.needs_grad.push(needs_grad);
        Ok(Act(at))
    }

    /// How many tensors the tape holds.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn shape(&self, a: Act) -> Shape {
        self.shapes[a.0]
    }

    pub fn data(&self, a: Act) -> &[f64] {
        &self.values[a.0]
    }

    /// The tensor as an f32 host tensor.
    pub fn host(&self, a: Act) -> HostTensor {
        HostTensor::new(
            self.shape(a),
            self.data(a).iter().map(|&v| v as f32).collect(),
        )
    }
}

/// The network's layers, parameters widened to f64 once.
pub struct CpuNet<'a> {
    w: &'a Weights,
    params: BTreeMap<String, Vec<f64>>,
}

impl<'a> CpuNet<'a> {
    pub fn new(w: &'a Weights) -> Self {
        let params = w
            .params
            .iter()
            .map(|(k, p)| (k.clone(), p.data.iter().map(|&v| v as f64).collect()))
            .collect();
        Self { w, params }
    }

    fn param(&self, key: &str) -> Result<&[f64]> {
        self.params
            .get(key)
            .map(Vec::as_slice)
            .ok_or_else(|| Error::InvalidArgument(format!("weights lack '{key}'")))
    }

    /// `act(conv(concat(inputs)) + bias)`; the bias where the weights have one.
    fn conv(
        &self,
        tape: &mut Tape,
        layer: &str,
        inputs: &[Act],
        stride: usize,
        act: Activation,
    ) -> Result<Act> {
        let shape = &self.w.get(&format!("{layer}.weight"))?.shape;
        let first = inputs
            .first()
            .map(|&a| tape.shape(a))
            .ok_or_else(|| Error::InvalidArgument(format!("{layer}: conv without inputs")))?;
        let cin: usize = inputs.iter().map(|&a| tape.shape(a).c).sum();
        let consistent = inputs.iter().all(|&a| {
            let s = tape.shape(a);
            (s.n, s.h, s.w) == (first.n, first.h, first.w)
        });
        if shape.len() != 4 || shape[1] != cin || !consistent || inputs.len() > MAX_INPUTS {
            return Err(Error::shape(
                "reference conv",
                format!(
                    "{layer}: weight {shape:?} on {} inputs of {cin} channels in all",
                    inputs.len()
                ),
            ));
        }
        let desc = Conv2dDesc {
            cin,
            cout: shape[0],
            kernel: shape[2],
            stride,
            pad: shape[2] / 2,
        };
        let (oh, ow) = desc.output_hw(first.h, first.w);
        if oh == 0 || ow == 0 {
            return Err(Error::shape(
                "reference conv",
                format!("{layer}: kernel {} does not fit {first}", desc.kernel),
            ));
        }
        let bias = match self.w.params.contains_key(&format!("{layer}.bias")) {
            true => Some(self.param(&format!("{layer}.bias"))?),
            false => None,
        };
        let ins: Vec<(&[f64], Shape)> = inputs
            .iter()
            .map(|&a| (tape.data(a), tape.shape(a)))
            .collect();
        let pre = conv2d_ref(desc, &ins, self.param(&format!("{layer}.weight"))?, bias);
        let out = tape.push(
            Shape::new(first.n, desc.cout, oh, ow),
            activation_ref(act, &pre),
            true,
        )?;
        tape.nodes.push(Node::Conv {
            layer: layer.to_string(),
            desc,
            inputs: inputs.to_vec(),
            out,
            act,
        });
        Ok(out)
    }

    /// `act(bn(x) (+ residual))` in the tape's mode.
    fn bn(
        &self,
        tape: &mut Tape,
        layer: &str,
        x: Act,
        residual: Option<Act>,
        act: Activation,
    ) -> Result<Act> {
        let shape = tape.shape(x);
        let p = |f: &str| self.param(&format!("{layer}.{f}"));
        let (gamma, beta) = (p("weight")?, p("bias")?);
        let (rm, rv) = (p("running_mean")?, p("running_var")?);
        if [gamma, beta, rm, rv].iter().any(|v| v.len() != shape.c)
            || residual.is_some_and(|r| tape.shape(r) != shape)
        {
            return Err(Error::shape(
                "reference batch norm",
                format!("{layer}: parameters or residual do not fit {shape}"),
            ));
        }
        let f = batch_norm_ref(
            shape,
            tape.bn_mode,
            tape.data(x),
            gamma,
            beta,
            rm,
            rv,
            BN_EPS as f64,
            residual.map(|r| tape.data(r)),
            act,
        );
        let y = tape.push(shape, f.y, true)?;
        tape.nodes.push(Node::Bn {
            layer: layer.to_string(),
            x,
            residual,
            act,
            y,
            mean: f.mean,
            invstd: f.invstd,
        });
        Ok(y)
    }

    #[allow(clippy::too_many_arguments)]
    fn conv_bn(
        &self,
        tape: &mut Tape,
        conv: &str,
        bn: &str,
        x: Act,
        stride: usize,
        residual: Option<Act>,
        act: Activation,
    ) -> Result<Act> {
        let z = self.conv(tape, conv, &[x], stride, Activation::None)?;
        self.bn(tape, bn, z, residual, act)
    }

    fn max_pool(tape: &mut Tape, x: Act) -> Result<Act> {
        let shape = tape.shape(x);
        let out = max_pool2d_output(shape, 3, 2, 1);
        if out.is_empty() {
            return Err(Error::shape("reference max pool", format!("{shape}")));
        }
        let v = max_pool2d_ref(shape, tape.data(x), 3, 2, 1);
        let y = tape.push(out, v, tape.needs_grad[x.0])?;
        tape.nodes.push(Node::MaxPool { x, y });
        Ok(y)
    }

    fn upsample(tape: &mut Tape, x: Act) -> Result<Act> {
        let shape = tape.shape(x);
        let v = upsample_bilinear2x_ref(shape, tape.data(x));
        let y = tape.push(upsample_bilinear2x_output(shape), v, tape.needs_grad[x.0])?;
        tape.nodes.push(Node::Upsample { x, y });
        Ok(y)
    }

    fn grid_sample(tape: &mut Tape, features: Act, uv: Act) -> Result<Act> {
        let (f, g) = (tape.shape(features), tape.shape(uv));
        if f.n != g.n || g.c < 2 {
            return Err(Error::shape(
                "reference grid sample",
                format!("features {f}, uv {g}"),
            ));
        }
        let v = grid_sample_uv_ref(f, tape.data(features), g, tape.data(uv));
        let y = tape.push(Shape::new(f.n, f.c, g.h, g.w), v, true)?;
        tape.nodes.push(Node::GridSample { features, uv, y });
        Ok(y)
    }

    fn add(tape: &mut Tape, a: Act, b: Act) -> Result<Act> {
        let shape = tape.shape(a);
        if tape.shape(b) != shape {
            return Err(Error::shape(
                "reference add",
                format!("{shape} + {}", tape.shape(b)),
            ));
        }
        let v = tape.data(a).iter().zip(tape.data(b)).map(|(x, y)| x + y);
        let v = v.collect();
        let y = tape.push(shape, v, true)?;
        tape.nodes.push(Node::Add { a, b, y });
        Ok(y)
    }

    /// The encoder and AffineNet on `image` [N, 3, S, S]; returns I^0..I^4 (index = level).
    pub fn affine(&self, tape: &mut Tape, image: Act) -> Result<Vec<Act>> {
        let (relu, none) = (Activation::Relu, Activation::None);
        let bb = self.w.config.backbone;
        let c1 = self.conv_bn(tape, "encoder.conv1", "encoder.bn1", image, 2, None, relu)?;
        let mut x = Self::max_pool(tape, c1)?;
        let mut taps = vec![c1];
        for (l, &blocks) in bb.blocks().iter().enumerate() {
            for j in 0..blocks {
                let p = format!("encoder.layer{}.{j}", l + 1);
                // ResNet v1.5: the stride sits on the 3×3 conv of the first block. The order
                // of the layers is `train::net`'s, so that a pinned tape lines up with its tape.
                let stride = if l > 0 && j == 0 { 2 } else { 1 };
                let identity = |tape: &mut Tape, x| -> Result<Act> {
                    if self
                        .w
                        .params
                        .contains_key(&format!("{p}.downsample.0.weight"))
                    {
                        let (d, b) = (format!("{p}.downsample.0"), format!("{p}.downsample.1"));
                        self.conv_bn(tape, &d, &b, x, stride, None, none)
                    } else {
                        Ok(x)
                    }
                };
                let cb = |tape: &mut Tape, x, n: usize, s, res, act| {
                    let (c, b) = (format!("{p}.conv{n}"), format!("{p}.bn{n}"));
                    self.conv_bn(tape, &c, &b, x, s, res, act)
                };
                x = if bb.bottleneck() {
                    let t = cb(tape, x, 1, 1, None, relu)?;
                    let t = cb(tape, t, 2, stride, None, relu)?;
                    let id = identity(tape, x)?;
                    cb(tape, t, 3, 1, Some(id), relu)?
                } else {
                    let t = cb(tape, x, 1, stride, None, relu)?;
                    let id = identity(tape, x)?;
                    cb(tape, t, 2, 1, Some(id), relu)?
                };
            }
            taps.push(x);
        }
        // Laterals E^k = Conv3×3(C_k).
        let e = taps
            .iter()
            .enumerate()
            .map(|(k, &t)| self.conv(tape, &format!("lateral.{}", k + 1), &[t], 1, none))
            .collect::<Result<Vec<_>>>()?;
        let up_bn = |tape: &mut Tape, inputs: &[Act], name: String| -> Result<Act> {
            let z = self.conv(tape, &format!("{name}.conv"), inputs, 1, none)?;
            self.bn(tape, &format!("{name}.bn"), z, None, relu)
        };
        let head = |tape: &mut Tape, x: Act, i: usize| {
            self.conv(
                tape,
                &format!("decoder.head.{i}"),
                &[x],
                1,
                Activation::Sigmoid,
            )
        };
        // AffineNet: D'^4 from Up(E^5), then the affine connection at every level.
        let u = Self::upsample(tape, e[4])?;
        let mut d_prime = up_bn(tape, &[u], "decoder.up.4".into())?;
        let mut prev = head(tape, d_prime, 4)?;
        let mut uv = vec![prev];
        for i in (0..4).rev() {
            let sampled = Self::grid_sample(tape, e[i], prev)?;
            let a = Self::upsample(tape, sampled)?;
            let ud = Self::upsample(tape, d_prime)?;
            let d = up_bn(tape, &[ud], format!("decoder.up.{i}"))?;
            let ui = Self::upsample(tape, prev)?;
            d_prime = up_bn(tape, &[a, d, ui], format!("decoder.fuse.{i}"))?;
            prev = head(tape, d_prime, i)?;
            uv.push(prev);
        }
        uv.reverse();
        Ok(uv)
    }

    /// SRNet on `input` (a coarse map); returns the fine map (`input + SRCNN(input)` when
    /// `sr_residual`).
    pub fn sr(&self, tape: &mut Tape, input: Act) -> Result<Act> {
        let relu = Activation::Relu;
        let s1 = self.conv(tape, "srnet.conv1", &[input], 1, relu)?;
        let s2 = self.conv(tape, "srnet.conv2", &[s1], 1, relu)?;
        let s3 = self.conv(tape, "srnet.conv3", &[s2], 1, Activation::None)?;
        if !self.w.config.sr_residual {
            return Ok(s3);
        }
        Self::add(tape, s3, input)
    }

    /// The gradient of a loss w.r.t. every parameter the tape used, by weights-file name, given
    /// the loss's gradient w.r.t. some of the tape's tensors (`seeds`).
    pub fn backward(
        &self,
        tape: &Tape,
        seeds: &[(Act, &[f64])],
    ) -> Result<BTreeMap<String, Vec<f64>>> {
        let mut grads: Vec<Option<Vec<f64>>> = vec![None; tape.values.len()];
        let add_to = |grads: &mut Vec<Option<Vec<f64>>>, a: Act, g: &[f64]| {
            if !tape.needs_grad[a.0] {
                return;
            }
            match &mut grads[a.0] {
                Some(t) => t.iter_mut().zip(g).for_each(|(t, g)| *t += g),
                slot => *slot = Some(g.to_vec()),
            }
        };
        for &(a, g) in seeds {
            if g.len() != tape.shape(a).len() {
                return Err(Error::shape(
                    "reference backward",
                    format!("seed of {} values for {}", g.len(), tape.shape(a)),
                ));
            }
            add_to(&mut grads, a, g);
        }
        let mut params: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        let mut add_param = |key: String, g: Vec<f64>| match params.get_mut(&key) {
            Some(t) => t.iter_mut().zip(&g).for_each(|(t, g)| *t += g),
            None => {
                params.insert(key, g);
            }
        };
        for node in tape.nodes.iter().rev() {
            match node {
                Node::Conv {
                    layer,
                    desc,
                    inputs,
                    out,
                    act,
                } => {
                    let Some(g) = grads[out.0].take() else {
                        continue;
                    };
                    let g_pre = activation_backward_ref(*act, tape.data(*out), &g);
                    let ins: Vec<(&[f64], Shape)> = inputs
                        .iter()
                        .map(|&a| (tape.data(a), tape.shape(a)))
                        .collect();
                    let weight = self.param(&format!("{layer}.weight"))?;
                    let (dx, dw, db) = conv2d_backward_ref(*desc, &ins, weight, &g_pre);
                    add_param(format!("{layer}.weight"), dw);
                    if self.params.contains_key(&format!("{layer}.bias")) {
                        add_param(format!("{layer}.bias"), db);
                    }
                    for (&a, d) in inputs.iter().zip(&dx) {
                        add_to(&mut grads, a, d);
                    }
                }
                Node::Bn {
                    layer,
                    x,
                    residual,
                    act,
                    y,
                    mean,
                    invstd,
                } => {
                    let Some(g) = grads[y.0].take() else {
                        continue;
                    };
                    let b = batch_norm_backward_ref(
                        tape.shape(*x),
                        tape.bn_mode,
                        tape.data(*x),
                        self.param(&format!("{layer}.weight"))?,
                        mean,
                        invstd,
                        tape.data(*y),
                        *act,
                        &g,
                    );
                    add_param(format!("{layer}.weight"), b.grad_gamma);
                    add_param(format!("{layer}.bias"), b.grad_beta);
                    add_to(&mut grads, *x, &b.grad_x);
                    if let Some(r) = residual {
                        add_to(&mut grads, *r, &b.grad_residual);
                    }
                }
                Node::MaxPool { x, y } => {
                    let Some(g) = grads[y.0].take() else {
                        continue;
                    };
                    let d = max_pool2d_backward_ref(tape.shape(*x), tape.data(*x), &g, 3, 2, 1);
                    add_to(&mut grads, *x, &d);
                }
                Node::Upsample { x, y } => {
                    let Some(g) = grads[y.0].take() else {
                        continue;
                    };
                    let d = upsample_bilinear2x_backward_ref(tape.shape(*x), &g);
                    add_to(&mut grads, *x, &d);
                }
                Node::GridSample { features, uv, y } => {
                    let Some(g) = grads[y.0].take() else {
                        continue;
                    };
                    let (gf, gu) = grid_sample_uv_backward_ref(
                        tape.shape(*features),
                        tape.data(*features),
                        tape.shape(*uv),
                        tape.data(*uv),
                        &g,
                    );
                    add_to(&mut grads, *features, &gf);
                    add_to(&mut grads, *uv, &gu);
                }
                Node::Add { a, b, y } => {
                    let Some(g) = grads[y.0].take() else {
                        continue;
                    };
                    add_to(&mut grads, *a, &g);
                    add_to(&mut grads, *b, &g);
                }
            }
        }
        Ok(params)
    }
}

/// Runs the inference network on the CPU (batch norm on running statistics): `image` is
/// [N, 3, S, S], normalised.
pub fn forward(w: &Weights, image: &HostTensor) -> Result<Outputs> {
    let net = CpuNet::new(w);
    let mut tape = Tape::new(BnMode::Frozen);
    let x = tape.input(image.shape, image.data.iter().map(|&v| v as f64).collect())?;
    let uv = net.affine(&mut tape, x)?;
    let sr = net.sr(&mut tape, uv[0])?;
    Ok(Outputs {
        uv: uv.iter().map(|&a| tape.host(a)).collect(),
        sr: tape.host(sr),
    })
}
