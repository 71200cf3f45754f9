//! The network in training form: the same layers as `model::network`, but with batch norm kept
//! (batch statistics, running statistics updated), every activation kept for the backward, and
//! parameters, gradients and optimiser state living on the GPU.
//!
//! The forward is recorded as a [`Tape`] of nodes; the backward walks
//! it in reverse.

use std::collections::{BTreeMap, HashMap};

use crate::error::{Error, Result};
use crate::gpu::{download_many, GpuContext, Recorder, Shape, Tensor};
use crate::model::config::ModelConfig;
use crate::model::weights::{expected_shapes, Param, Weights};
use crate::ops::activation_grad::{accumulate, activation_backward};
use crate::ops::batch_norm_train::BatchNormTrain;
use crate::ops::conv2d::{Activation, Conv2dDesc};
use crate::ops::conv2d_grad::TrainConv;
use crate::ops::grid_sample::grid_sample_uv;
use crate::ops::grid_sample_grad::grid_sample_uv_backward;
use crate::ops::pool::{max_pool2d, max_pool2d_output};
use crate::ops::pool_grad::max_pool2d_backward;
use crate::ops::upsample::{upsample_bilinear2x, upsample_bilinear2x_output};
use crate::ops::upsample_grad::upsample_bilinear2x_backward;
use crate::train::tape::{Act, Grads, Node, Tape};

/// Which part of the network a run trains (paper §3.3: AffineNet first, then SRNet).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Encoder, laterals and decoder, supervised on I^0..I^3.
    Affine,
    /// SRNet alone, on ground-truth coarse maps.
    Sr,
}

impl Stage {
    /// Whether this stage trains the layer `name` (SRNet's layers are `srnet.*`).
    pub fn trains(self, name: &str) -> bool {
        (self == Stage::Sr) == name.starts_with("srnet.")
    }

    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "affine" => Ok(Stage::Affine),
            "sr" => Ok(Stage::Sr),
            other => Err(Error::InvalidArgument(format!(
                "unknown stage '{other}' (expected 'affine' or 'sr')"
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Stage::Affine => "affine",
            Stage::Sr => "sr",
        }
    }
}

/// A conv layer with its gradient buffers.
pub struct ConvLayer {
    pub name: String,
    pub conv: TrainConv,
    pub grad_weight: Tensor,
    pub grad_bias: Option<Tensor>,
}

/// A batch-norm layer with its gradient buffers.
pub struct BnLayer {
    pub name: String,
    pub bn: BatchNormTrain,
    pub grad_gamma: Tensor,
    pub grad_beta: Tensor,
}

/// Indices into [`TrainNet::convs`] / [`TrainNet::bns`]: a conv and the BN that follows it.
#[derive(Clone, Copy, Debug)]
struct ConvBn {
    conv: usize,
    bn: usize,
}

enum BlockLayers {
    Basic {
        c1: ConvBn,
        c2: ConvBn,
        down: Option<ConvBn>,
    },
    Bottleneck {
        c1: ConvBn,
        c2: ConvBn,
        c3: ConvBn,
        down: Option<ConvBn>,
    },
}

/// The trainable network: parameters, gradients and the layer structure.
pub struct TrainNet {
    pub config: ModelConfig,
    pub convs: Vec<ConvLayer>,
    pub bns: Vec<BnLayer>,
    stem: ConvBn,
    blocks: Vec<Vec<BlockLayers>>,
    laterals: Vec<usize>,
    up: Vec<ConvBn>,
    fuse: Vec<ConvBn>,
    heads: Vec<usize>,
    sr: [usize; 3],
}

/// Conv stride as `model::network` uses it (v1.5: the stride sits on the 3×3 conv).
fn encoder_stride(name: &str, bottleneck: bool) -> usize {
    // encoder.conv1 and every first block of layers 2..4.
    if name == "encoder.conv1" {
        return 2;
    }
    let first_of_strided = ["layer2.0", "layer3.0", "layer4.0"]
        .iter()
        .any(|l| name.starts_with(&format!("encoder.{l}.")));
    if !first_of_strided {
        return 1;
    }
    if name.ends_with(".downsample.0") {
        return 2;
    }
    let strided_conv = if bottleneck { ".conv2" } else { ".conv1" };
    usize::from(name.ends_with(strided_conv)) + 1
}

impl TrainNet {
    /// Uploads `w` (BN kept, not folded).
    pub fn new(ctx: &GpuContext, w: &Weights) -> Result<Self> {
        let c = &w.config;
        let bottleneck = c.backbone.bottleneck();
        let mut convs = Vec::new();
        let mut bns = Vec::new();
        let mut conv_index = HashMap::new();
        let mut bn_index = HashMap::new();
        for (key, shape) in expected_shapes(c) {
            let Some(name) = key.strip_suffix(".weight") else {
                continue;
            };
            if shape.len() == 4 {
                let (cout, cin, k) = (shape[0], shape[1], shape[2]);
                let stride = if name.starts_with("encoder.") {
                    encoder_stride(name, bottleneck)
                } else {
                    1
                };
                let desc = Conv2dDesc {
                    cin,
                    cout,
                    kernel: k,
                    stride,
                    pad: k / 2,
                };
                let bias = w.params.get(&format!("{name}.bias"));
                let act = conv_activation(name);
                let conv = TrainConv::new(
                    ctx,
                    desc,
                    &w.get(&key)?.data,
                    bias.map(|b| b.data.as_slice()),
                    act,
                )?;
                let grad_weight = Tensor::empty(ctx, conv.weight.shape(), "grad weight")?;
                let grad_bias = match &conv.bias {
                    Some(b) => Some(Tensor::empty(ctx, b.shape(), "grad bias")?),
                    None => None,
                };
                conv_index.insert(name.to_string(), convs.len());
                convs.push(ConvLayer {
                    name: name.to_string(),
                    conv,
                    grad_weight,
                    grad_bias,
                });
            } else if w.params.contains_key(&format!("{name}.running_mean")) {
                let get = |s: &str| w.get(&format!("{name}.{s}")).map(|p| p.data.as_slice());
                let bn = BatchNormTrain::new(
                    ctx,
                    get("weight")?,
                    get("bias")?,
                    get("running_mean")?,
                    get("running_var")?,
                )?;
                let grad_gamma = Tensor::empty(ctx, bn.gamma.shape(), "grad gamma")?;
                let grad_beta = Tensor::empty(ctx, bn.beta.shape(), "grad beta")?;
                bn_index.insert(name.to_string(), bns.len());
                bns.push(BnLayer {
                    name: name.to_string(),
                    bn,
                    grad_gamma,
                    grad_beta,
                });
            }
        }
        let conv_of = |n: &str| {
            conv_index
                .get(n)
                .copied()
                .ok_or_else(|| Error::InvalidArgument(format!("weights lack conv '{n}'")))
        };
        let bn_of = |n: &str| {
            bn_index
                .get(n)
                .copied()
                .ok_or_else(|| Error::InvalidArgument(format!("weights lack batch norm '{n}'")))
        };
        let pair = |conv: &str, bn: &str| -> Result<ConvBn> {
            Ok(ConvBn {
                conv: conv_of(conv)?,
                bn: bn_of(bn)?,
            })
        };
        let stem = pair("encoder.conv1", "encoder.bn1")?;
        let mut blocks = Vec::new();
        for (l, &count) in c.backbone.blocks().iter().enumerate() {
            let mut layer = Vec::new();
            for j in 0..count {
                let p = format!("encoder.layer{}.{j}", l + 1);
                let cb = |n: usize| pair(&format!("{p}.conv{n}"), &format!("{p}.bn{n}"));
                let down = if conv_index.contains_key(&format!("{p}.downsample.0")) {
                    Some(pair(
                        &format!("{p}.downsample.0"),
                        &format!("{p}.downsample.1"),
                    )?)
                } else {
                    None
                };
                layer.push(if bottleneck {
                    BlockLayers::Bottleneck {
                        c1: cb(1)?,
                        c2: cb(2)?,
                        c3: cb(3)?,
                        down,
                    }
                } else {
                    BlockLayers::Basic {
                        c1: cb(1)?,
                        c2: cb(2)?,
                        down,
                    }
                });
            }
            blocks.push(layer);
        }
        let laterals = (1..=5)
            .map(|k| conv_of(&format!("lateral.{k}")))
            .collect::<Result<Vec<_>>>()?;
        let up = (0..5)
            .map(|i| {
                pair(
                    &format!("decoder.up.{i}.conv"),
                    &format!("decoder.up.{i}.bn"),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let fuse = (0..4)
            .map(|i| {
                pair(
                    &format!("decoder.fuse.{i}.conv"),
                    &format!("decoder.fuse.{i}.bn"),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let heads = (0..5)
            .map(|i| conv_of(&format!("decoder.head.{i}")))
            .collect::<Result<Vec<_>>>()?;
        let sr = [
            conv_of("srnet.conv1")?,
            conv_of("srnet.conv2")?,
            conv_of("srnet.conv3")?,
        ];
        Ok(Self {
            config: c.clone(),
            convs,
            bns,
            stem,
            blocks,
            laterals,
            up,
            fuse,
            heads,
            sr,
        })
    }

    /// The trainable tensors of `stage` with their gradients, named as in the weights file.
    pub fn parameters(&self, stage: Stage) -> Vec<(String, Tensor, Tensor)> {
        let mut out = Vec::new();
        for c in self.convs.iter().filter(|c| stage.trains(&c.name)) {
            out.push((
                format!("{}.weight", c.name),
                c.conv.weight.clone(),
                c.grad_weight.clone(),
            ));
            if let (Some(b), Some(g)) = (&c.conv.bias, &c.grad_bias) {
                out.push((format!("{}.bias", c.name), b.clone(), g.clone()));
            }
        }
        for b in self.bns.iter().filter(|b| stage.trains(&b.name)) {
            out.push((
                format!("{}.weight", b.name),
                b.bn.gamma.clone(),
                b.grad_gamma.clone(),
            ));
            out.push((
                format!("{}.bias", b.name),
                b.bn.beta.clone(),
                b.grad_beta.clone(),
            ));
        }
        out
    }

    /// The batch-norm running statistics that training `stage` updates (`<layer>.running_mean`,
    /// `<layer>.running_var`): the layers of the stage.
    pub fn running_statistics(&self, stage: Stage) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for b in self.bns.iter().filter(|b| stage.trains(&b.name)) {
            out.push((
                format!("{}.running_mean", b.name),
                b.bn.running_mean.clone(),
            ));
            out.push((format!("{}.running_var", b.name), b.bn.running_var.clone()));
        }
        out
    }

    /// Every tensor of the weights file (parameters and running statistics), by name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for c in &self.convs {
            out.push((format!("{}.weight", c.name), c.conv.weight.clone()));
            if let Some(b) = &c.conv.bias {
                out.push((format!("{}.bias", c.name), b.clone()));
            }
        }
        for b in &self.bns {
            out.push((format!("{}.weight", b.name), b.bn.gamma.clone()));
            out.push((format!("{}.bias", b.name), b.bn.beta.clone()));
            out.push((
                format!("{}.running_mean", b.name),
                b.bn.running_mean.clone(),
            ));
            out.push((format!("{}.running_var", b.name), b.bn.running_var.clone()));
        }
        out
    }

    /// Downloads the current weights (one readback).
    pub fn to_weights(&self, ctx: &GpuContext) -> Result<Weights> {
        let named = self.named_tensors();
        let tensors: Vec<&Tensor> = named.iter().map(|(_, t)| t).collect();
        let data = download_many(ctx, &tensors)?;
        let shapes: HashMap<String, Vec<usize>> =
            expected_shapes(&self.config).into_iter().collect();
        let mut params = BTreeMap::new();
        for ((name, _), data) in named.into_iter().zip(data) {
            let shape = shapes
                .get(&name)
                .cloned()
                .ok_or_else(|| Error::InvalidArgument(format!("no shape known for '{name}'")))?;
            params.insert(name, Param { shape, data });
        }
        Weights::new(self.config.clone(), params, "trained weights")
    }

    /// Uploads values for any of [`Self::named_tensors`] (a checkpoint).
    pub fn load_tensors(&self, ctx: &GpuContext, params: &BTreeMap<String, Param>) -> Result<()> {
        for (name, t) in self.named_tensors() {
            let p = params.get(&name).ok_or_else(|| {
                Error::InvalidArgument(format!("checkpoint lacks tensor '{name}'"))
            })?;
            if p.data.len() != t.shape().len() {
                return Err(Error::InvalidArgument(format!(
                    "checkpoint tensor '{name}' holds {} values, the network needs {}",
                    p.data.len(),
                    t.shape().len()
                )));
            }
            t.upload(ctx, &p.data)?;
        }
        Ok(())
    }

    /// Re-packs every conv of `stage` for the forward kernel (after an optimiser step).
    pub fn record_pack(&self, rec: &mut Recorder, stage: Stage) -> Result<()> {
        for c in &self.convs {
            if (stage == Stage::Sr) == c.name.starts_with("srnet.") {
                rec.label(&c.name);
                c.conv.record_pack(rec)?;
            }
        }
        Ok(())
    }

    fn conv(
        &self,
        rec: &mut Recorder,
        tape: &mut Tape,
        layer: usize,
        inputs: &[Act],
        label: &str,
    ) -> Result<Act> {
        let conv = &self.convs[layer].conv;
        let shapes: Vec<Shape> = inputs.iter().map(|&a| tape.get(a).shape()).collect();
        let out = tape.alloc(rec.ctx(), conv.output_shape(&shapes)?, label)?;
        let ins: Vec<&Tensor> = inputs.iter().map(|&a| tape.get(a)).collect();
        rec.label(&self.convs[layer].name);
        conv.record_forward(rec, &ins, tape.get(out))?;
        tape.nodes.push(Node::Conv {
            layer,
            inputs: inputs.to_vec(),
            out,
            act: conv_activation(&self.convs[layer].name),
        });
        Ok(out)
    }

    #[allow(clippy::too_many_arguments)]
    fn bn(
        &self,
        rec: &mut Recorder,
        tape: &mut Tape,
        layer: usize,
        x: Act,
        residual: Option<Act>,
        act: Activation,
        label: &str,
    ) -> Result<Act> {
        let y = tape.alloc(rec.ctx(), tape.get(x).shape(), label)?;
        rec.label(&self.bns[layer].name);
        self.bns[layer].bn.record_forward(
            rec,
            tape.bn_mode,
            tape.get(x),
            residual.map(|r| tape.get(r)),
            act,
            tape.get(y),
        )?;
        tape.nodes.push(Node::Bn {
            layer,
            x,
            residual,
            act,
            y,
        });
        Ok(y)
    }

    #[allow(clippy::too_many_arguments)]
    fn conv_bn(
        &self,
        rec: &mut Recorder,
        tape: &mut Tape,
        cb: ConvBn,
        inputs: &[Act],
        residual: Option<Act>,
        act: Activation,
        label: &str,
    ) -> Result<Act> {
        let z = self.conv(rec, tape, cb.conv, inputs, label)?;
        self.bn(rec, tape, cb.bn, z, residual, act, label)
    }

    fn upsample(rec: &mut Recorder, tape: &mut Tape, x: Act) -> Result<Act> {
        let y = tape.alloc(
            rec.ctx(),
            upsample_bilinear2x_output(tape.get(x).shape()),
            "up",
        )?;
        upsample_bilinear2x(rec, tape.get(x), tape.get(y))?;
        tape.nodes.push(Node::Upsample { x, y });
        Ok(y)
    }

    /// Records the forward of the encoder and AffineNet on `image`; returns I^0..I^4 (index =
    /// level). The tape keeps every activation the backward needs.
    pub fn record_affine(
        &self,
        rec: &mut Recorder,
        tape: &mut Tape,
        image: Act,
    ) -> Result<Vec<Act>> {
        let relu = Activation::Relu;
        let none = Activation::None;
        let c1 = self.conv_bn(rec, tape, self.stem, &[image], None, relu, "C1")?;
        let pooled_shape = max_pool2d_output(tape.get(c1).shape(), 3, 2, 1);
        let mut x = tape.alloc(rec.ctx(), pooled_shape, "maxpool")?;
        max_pool2d(rec, tape.get(c1), tape.get(x), 3, 2, 1)?;
        tape.nodes.push(Node::MaxPool { x: c1, y: x });
        let mut taps = vec![c1];
        for layer in &self.blocks {
            for block in layer {
                x = match block {
                    BlockLayers::Basic { c1, c2, down } => {
                        let t = self.conv_bn(rec, tape, *c1, &[x], None, relu, "block")?;
                        let identity = match down {
                            Some(d) => self.conv_bn(rec, tape, *d, &[x], None, none, "down")?,
                            None => x,
                        };
                        self.conv_bn(rec, tape, *c2, &[t], Some(identity), relu, "block")?
                    }
                    BlockLayers::Bottleneck { c1, c2, c3, down } => {
                        let t1 = self.conv_bn(rec, tape, *c1, &[x], None, relu, "block")?;
                        let t2 = self.conv_bn(rec, tape, *c2, &[t1], None, relu, "block")?;
                        let identity = match down {
                            Some(d) => self.conv_bn(rec, tape, *d, &[x], None, none, "down")?,
                            None => x,
                        };
                        self.conv_bn(rec, tape, *c3, &[t2], Some(identity), relu, "block")?
                    }
                };
            }
            taps.push(x);
        }
        // Laterals E^k = Conv3×3(C_k).
        let e = taps
            .iter()
            .zip(&self.laterals)
            .map(|(&tap, &l)| self.conv(rec, tape, l, &[tap], "E"))
            .collect::<Result<Vec<_>>>()?;
        // AffineNet: D'^4 from Up(E^5), then the affine connection at every level.
        let u = Self::upsample(rec, tape, e[4])?;
        let mut d_prime = self.conv_bn(rec, tape, self.up[4], &[u], None, relu, "D4")?;
        let mut uv = vec![self.conv(rec, tape, self.heads[4], &[d_prime], "I4")?];
        for i in (0..4).rev() {
            let prev = *uv.last().expect("coarser level first");
            let sh = tape.get(prev).shape();
            let fc = tape.get(e[i]).shape().c;
            let sampled = tape.alloc(rec.ctx(), Shape::new(sh.n, fc, sh.h, sh.w), "sampled")?;
            grid_sample_uv(rec, tape.get(e[i]), tape.get(prev), tape.get(sampled))?;
            tape.nodes.push(Node::GridSample {
                features: e[i],
                uv: prev,
                y: sampled,
            });
            let a = Self::upsample(rec, tape, sampled)?;
            let ud = Self::upsample(rec, tape, d_prime)?;
            let d = self.conv_bn(rec, tape, self.up[i], &[ud], None, relu, "D")?;
            let ui = Self::upsample(rec, tape, prev)?;
            d_prime = self.conv_bn(rec, tape, self.fuse[i], &[a, d, ui], None, relu, "D'")?;
            uv.push(self.conv(rec, tape, self.heads[i], &[d_prime], "I")?);
        }
        uv.reverse();
        Ok(uv)
    }

    /// Records SRNet on `input` (a coarse map); returns the fine map. The residual connection
    /// (`sr_residual`) is an accumulate of the input's gradient, recorded as a node.
    pub fn record_sr(&self, rec: &mut Recorder, tape: &mut Tape, input: Act) -> Result<Act> {
        let s1 = self.conv(rec, tape, self.sr[0], &[input], "sr1")?;
        let s2 = self.conv(rec, tape, self.sr[1], &[s1], "sr2")?;
        let s3 = self.conv(rec, tape, self.sr[2], &[s2], "sr3")?;
        if !self.config.sr_residual {
            return Ok(s3);
        }
        let out = tape.alloc(rec.ctx(), tape.get(s3).shape(), "sr")?;
        crate::ops::activation_grad::copy(rec, tape.get(s3), tape.get(out))?;
        accumulate(rec, tape.get(input), tape.get(out), 1.0)?;
        tape.nodes.push(Node::Add {
            a: s3,
            b: input,
            y: out,
        });
        Ok(out)
    }

    /// Each batch norm's input on `tape`, by layer name (for inspecting a forward).
    pub fn bn_inputs(&self, tape: &Tape) -> Vec<(String, Act)> {
        tape.nodes
            .iter()
            .filter_map(|n| match n {
                Node::Bn { layer, x, .. } => Some((self.bns[*layer].name.clone(), *x)),
                _ => None,
            })
            .collect()
    }

    /// Multiply-adds of a training step on `tape`: every conv's forward, its weight gradient
    /// and, where its input needs one, its input gradient (each as many as the forward).
    pub fn step_macs(&self, tape: &Tape) -> u64 {
        let mut total = 0;
        for node in &tape.nodes {
            if let Node::Conv { layer, inputs, .. } = node {
                let i = tape.get(inputs[0]).shape();
                let m = self.convs[*layer].conv.desc.macs(i.n, i.h, i.w);
                let input_grad = inputs.iter().all(|a| tape.needs_grad[a.0]);
                total += m * if input_grad { 3 } else { 2 };
            }
        }
        total
    }

    /// Records the backward of every node of `tape`, in reverse. Gradients of the tape's
    /// outputs must already be written into `grads` (the losses, through [`Grads::seed`]).
    /// Parameter gradients are overwritten.
    pub fn record_backward(
        &self,
        rec: &mut Recorder,
        tape: &Tape,
        grads: &mut Grads,
    ) -> Result<()> {
        for node in tape.nodes.iter().rev() {
            match node {
                Node::Conv {
                    layer,
                    inputs,
                    out,
                    act,
                } => {
                    let Some(g) = grads.written_grad(*out) else {
                        continue;
                    };
                    let l = &self.convs[*layer];
                    rec.label(&l.name);
                    // The pre-activation gradient.
                    let g_pre = if *act == Activation::None {
                        g
                    } else {
                        let t = grads.pool.take(g.shape())?;
                        activation_backward(rec, *act, tape.get(*out), &g, &t, false)?;
                        t
                    };
                    let ins: Vec<&Tensor> = inputs.iter().map(|&a| tape.get(a)).collect();
                    l.conv.record_backward_weight(
                        rec,
                        &ins,
                        &g_pre,
                        &l.grad_weight,
                        l.grad_bias.as_ref(),
                    )?;
                    let wanted: Vec<Act> = inputs
                        .iter()
                        .copied()
                        .filter(|&a| tape.needs_grad[a.0])
                        .collect();
                    if !wanted.is_empty() {
                        if wanted.len() != inputs.len() {
                            return Err(Error::InvalidArgument(
                                "a concatenated conv input without a gradient".into(),
                            ));
                        }
                        let targets = inputs
                            .iter()
                            .map(|&a| grads.target(tape, a))
                            .collect::<Result<Vec<_>>>()?;
                        let all_fresh = targets.iter().all(|(_, acc)| !acc);
                        let all_acc = targets.iter().all(|(_, acc)| *acc);
                        if all_fresh || all_acc {
                            let outs: Vec<&Tensor> = targets.iter().map(|(t, _)| t).collect();
                            l.conv.record_backward_input(rec, &g_pre, &outs, all_acc)?;
                        } else {
                            // Mixed: write into temporaries, then add each where needed.
                            let temps = targets
                                .iter()
                                .map(|(t, _)| grads.pool.take(t.shape()))
                                .collect::<Result<Vec<_>>>()?;
                            let outs: Vec<&Tensor> = temps.iter().collect();
                            l.conv.record_backward_input(rec, &g_pre, &outs, false)?;
                            for ((t, acc), tmp) in targets.iter().zip(temps) {
                                if *acc {
                                    accumulate(rec, &tmp, t, 1.0)?;
                                } else {
                                    crate::ops::activation_grad::copy(rec, &tmp, t)?;
                                }
                                grads.pool.give(tmp);
                            }
                        }
                    }
                    if *act != Activation::None {
                        grads.pool.give(g_pre);
                    }
                    grads.release(*out);
                }
                Node::Bn {
                    layer,
                    x,
                    residual,
                    act,
                    y,
                } => {
                    rec.label(&self.bns[*layer].name);
                    let Some(g) = grads.written_grad(*y) else {
                        continue;
                    };
                    let l = &self.bns[*layer];
                    let (gx, acc_x) = grads.target(tape, *x)?;
                    let res = match residual {
                        Some(r) if tape.needs_grad[r.0] => Some(grads.target(tape, *r)?),
                        _ => None,
                    };
                    l.bn.record_backward(
                        rec,
                        tape.bn_mode,
                        tape.get(*x),
                        tape.get(*y),
                        *act,
                        &g,
                        &gx,
                        acc_x,
                        &l.grad_gamma,
                        &l.grad_beta,
                        res.as_ref().map(|(t, acc)| (t, *acc)),
                    )?;
                    grads.release(*y);
                }
                Node::MaxPool { x, y } => {
                    let Some(g) = grads.written_grad(*y) else {
                        continue;
                    };
                    let (gx, acc) = grads.target(tape, *x)?;
                    max_pool2d_backward(rec, tape.get(*x), &g, &gx, 3, 2, 1, acc)?;
                    grads.release(*y);
                }
                Node::Upsample { x, y } => {
                    let Some(g) = grads.written_grad(*y) else {
                        continue;
                    };
                    if tape.needs_grad[x.0] {
                        let (gx, acc) = grads.target(tape, *x)?;
                        upsample_bilinear2x_backward(rec, &g, &gx, acc)?;
                    }
                    grads.release(*y);
                }
                Node::GridSample { features, uv, y } => {
                    let Some(g) = grads.written_grad(*y) else {
                        continue;
                    };
                    let (gf, acc_f) = grads.target(tape, *features)?;
                    let (gu, acc_u) = grads.target(tape, *uv)?;
                    grid_sample_uv_backward(
                        rec,
                        tape.get(*features),
                        tape.get(*uv),
                        &g,
                        &gf,
                        acc_f,
                        &gu,
                        acc_u,
                    )?;
                    grads.release(*y);
                }
                Node::Add { a, b, y } => {
                    let Some(g) = grads.written_grad(*y) else {
                        continue;
                    };
                    for &side in [a, b] {
                        if tape.needs_grad[side.0] {
                            let (t, acc) = grads.target(tape, side)?;
                            if acc {
                                accumulate(rec, &g, &t, 1.0)?;
                            } else {
                                crate::ops::activation_grad::copy(rec, &g, &t)?;
                            }
                        }
                    }
                    grads.release(*y);
                }
            }
        }
        Ok(())
    }
}

/// The activation fused into a conv of the weights file (see `TrainNet::new`).
fn conv_activation(name: &str) -> Activation {
    if name.starts_with("decoder.head.") {
        Activation::Sigmoid
    } else if name == "srnet.conv1" || name == "srnet.conv2" {
        Activation::Relu
    } else {
        Activation::None
    }
}
