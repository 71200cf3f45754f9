//! The GPU forward, laid out as the paper's tables: ResNet encoder → laterals E^1..E^5 →
//! AffineNet decoder (with the affine connection at every level) → SRNet.
//!
//! [`HandNet`] holds the packed layers. [`HandNet::plan`] allocates every buffer for one batch
//! size once and records the whole forward once; [`Forward::run`] uploads an image batch and
//! submits that recording: one submission per forward, nothing allocated per call.

use std::collections::HashMap;

use crate::error::{Error, Result};
use crate::gpu::{download_many, GpuContext, Recorder, Recording, Shape, Tensor};
use crate::model::config::ModelConfig;
use crate::model::layers::conv;
use crate::model::weights::Weights;
use crate::ops::conv2d::{Activation, Conv2d};
use crate::ops::grid_sample::grid_sample_uv;
use crate::ops::pool::{max_pool2d, max_pool2d_output};
use crate::ops::upsample::upsample_bilinear2x;

enum Block {
    Basic {
        conv1: Conv2d,
        conv2: Conv2d,
        downsample: Option<Conv2d>,
    },
    Bottleneck {
        conv1: Conv2d,
        conv2: Conv2d,
        conv3: Conv2d,
        downsample: Option<Conv2d>,
    },
}

struct Encoder {
    stem: Conv2d,
    layers: Vec<Vec<Block>>,
}

struct Decoder {
    /// `up[i]` makes D^i (D^4 from Up(E^5)).
    up: Vec<Conv2d>,
    /// `fuse[i]` makes D'^i from [A^i, D^i, Up(I^{i+1})], i = 0..3.
    fuse: Vec<Conv2d>,
    /// `head[i]` makes I^i.
    head: Vec<Conv2d>,
}

struct SrNet {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
}

/// The network's layers on the GPU, batch norm folded, activations and residuals fused.
pub struct HandNet {
    pub config: ModelConfig,
    encoder: Encoder,
    laterals: Vec<Conv2d>,
    decoder: Decoder,
    srnet: SrNet,
}

/// Multiply-adds of one forward, by part.
#[derive(Clone, Debug, Default)]
pub struct MacCount {
    pub parts: Vec<(String, u64)>,
}

impl MacCount {
    pub fn total(&self) -> u64 {
        self.parts.iter().map(|(_, m)| m).sum()
    }
}

/// Reuses buffers whose last reader has been recorded: dispatches run in order and wgpu puts
/// barriers between them, so a later write to a recycled buffer cannot race an earlier read.
struct TensorPool<'a> {
    ctx: &'a GpuContext,
    free: HashMap<usize, Vec<Tensor>>,
    owned: Vec<Tensor>,
}

impl<'a> TensorPool<'a> {
    fn new(ctx: &'a GpuContext) -> Self {
        Self {
            ctx,
            free: HashMap::new(),
            owned: Vec::new(),
        }
    }

    fn take(&mut self, shape: Shape, label: &str) -> Result<Tensor> {
        if let Some(t) = self.free.get_mut(&shape.len()).and_then(Vec::pop) {
            return t.reshaped(shape);
        }
        let t = Tensor::empty(self.ctx, shape, label)?;
        self.owned.push(t.clone());
        Ok(t)
    }

    fn give(&mut self, t: Tensor) {
        self.free.entry(t.shape().len()).or_default().push(t);
    }

    fn bytes(&self) -> u64 {
        self.owned.iter().map(|t| t.shape().bytes()).sum()
    }
}

/// One planned forward for a fixed batch size.
pub struct Forward {
    pub batch: usize,
    pub input: Tensor,
    /// I^0..I^4 (index = level: `uv[0]` is the full-resolution map).
    pub uv: Vec<Tensor>,
    pub sr: Tensor,
    pub macs: MacCount,
    /// Bytes of activation buffers the plan allocated (after reuse).
    pub activation_bytes: u64,
    recording: Recording,
    _buffers: Vec<Tensor>,
}

/// Downloaded outputs of one forward.
#[derive(Clone, Debug)]
pub struct Outputs {
    /// I^0..I^4 as host tensors, index = level.
    pub uv: Vec<crate::cpu::HostTensor>,
    pub sr: crate::cpu::HostTensor,
}

impl HandNet {
    pub fn new(ctx: &GpuContext, w: &Weights) -> Result<Self> {
        let c = &w.config;
        let bb = c.backbone;
        let stem = conv(
            ctx,
            w,
            "encoder.conv1",
            Some("encoder.bn1"),
            false,
            2,
            Activation::Relu,
        )?;
        let mut layers = Vec::new();
        for (l, &blocks) in bb.blocks().iter().enumerate() {
            let mut layer = Vec::new();
            for j in 0..blocks {
                let p = format!("encoder.layer{}.{j}", l + 1);
                let stride = if l > 0 && j == 0 { 2 } else { 1 };
                let downsample = if w.params.contains_key(&format!("{p}.downsample.0.weight")) {
                    Some(conv(
                        ctx,
                        w,
                        &format!("{p}.downsample.0"),
                        Some(&format!("{p}.downsample.1")),
                        false,
                        stride,
                        Activation::None,
                    )?)
                } else {
                    None
                };
                let cbr = |n: usize, s: usize, act: Activation| {
                    conv(
                        ctx,
                        w,
                        &format!("{p}.conv{n}"),
                        Some(&format!("{p}.bn{n}")),
                        false,
                        s,
                        act,
                    )
                };
                layer.push(if bb.bottleneck() {
                    // v1.5: the stride sits on the 3×3 conv.
                    Block::Bottleneck {
                        conv1: cbr(1, 1, Activation::Relu)?,
                        conv2: cbr(2, stride, Activation::Relu)?,
                        conv3: cbr(3, 1, Activation::Relu)?,
                        downsample,
                    }
                } else {
                    Block::Basic {
                        conv1: cbr(1, stride, Activation::Relu)?,
                        conv2: cbr(2, 1, Activation::Relu)?,
                        downsample,
                    }
                });
            }
            layers.push(layer);
        }
        let laterals = (1..=5)
            .map(|k| {
                conv(
                    ctx,
                    w,
                    &format!("lateral.{k}"),
                    None,
                    true,
                    1,
                    Activation::None,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let cbr = |name: String| {
            conv(
                ctx,
                w,
                &format!("{name}.conv"),
                Some(&format!("{name}.bn")),
                false,
                1,
                Activation::Relu,
            )
        };
        let up = (0..5)
            .map(|i| cbr(format!("decoder.up.{i}")))
            .collect::<Result<Vec<_>>>()?;
        let fuse = (0..4)
            .map(|i| cbr(format!("decoder.fuse.{i}")))
            .collect::<Result<Vec<_>>>()?;
        let head = (0..5)
            .map(|i| {
                conv(
                    ctx,
                    w,
                    &format!("decoder.head.{i}"),
                    None,
                    true,
                    1,
                    Activation::Sigmoid,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let sr = |n: usize, act| conv(ctx, w, &format!("srnet.conv{n}"), None, true, 1, act);
        let srnet = SrNet {
            conv1: sr(1, Activation::Relu)?,
            conv2: sr(2, Activation::Relu)?,
            conv3: sr(3, Activation::None)?,
        };
        Ok(Self {
            config: c.clone(),
            encoder: Encoder { stem, layers },
            laterals,
            decoder: Decoder { up, fuse, head },
            srnet,
        })
    }

    /// Allocates every buffer for `batch` images and records the forward once.
    /// With `timestamps`, each part (encoder, laterals, decoder, srnet) is timed on the GPU.
    pub fn plan(&self, ctx: &GpuContext, batch: usize, timestamps: bool) -> Result<Forward> {
        if batch == 0 {
            return Err(Error::InvalidArgument(
                "batch size must be at least 1".into(),
            ));
        }
        let s = self.config.input_size;
        let mut rec = Recorder::new(ctx);
        if timestamps {
            rec = rec.with_timestamps();
        }
        let mut p = Planner {
            rec,
            pool: TensorPool::new(ctx),
            macs: MacCount::default(),
            counted: 0,
        };
        let input = Tensor::empty(ctx, Shape::new(batch, 3, s, s), "image")?;

        // Encoder: C1 = relu(bn1(conv1(x))) before the max-pool; C2..C5 = layer outputs.
        p.stage("encoder");
        let c1 = p.conv(&self.encoder.stem, &[&input], None, "C1")?;
        let mut x = p
            .pool
            .take(max_pool2d_output(c1.shape(), 3, 2, 1), "maxpool")?;
        max_pool2d(&mut p.rec, &c1, &x, 3, 2, 1)?;
        let mut taps = vec![c1];
        for layer in &self.encoder.layers {
            for block in layer {
                let (y, identity) = match block {
                    Block::Basic {
                        conv1,
                        conv2,
                        downsample,
                    } => {
                        let t = p.conv(conv1, &[&x], None, "block")?;
                        let identity = p.optional_conv(downsample.as_ref(), &x)?;
                        let y =
                            p.conv(conv2, &[&t], Some(identity.as_ref().unwrap_or(&x)), "block")?;
                        p.pool.give(t);
                        (y, identity)
                    }
                    Block::Bottleneck {
                        conv1,
                        conv2,
                        conv3,
                        downsample,
                    } => {
                        let t1 = p.conv(conv1, &[&x], None, "block")?;
                        let t2 = p.conv(conv2, &[&t1], None, "block")?;
                        p.pool.give(t1);
                        let identity = p.optional_conv(downsample.as_ref(), &x)?;
                        let y = p.conv(
                            conv3,
                            &[&t2],
                            Some(identity.as_ref().unwrap_or(&x)),
                            "block",
                        )?;
                        p.pool.give(t2);
                        (y, identity)
                    }
                };
                if let Some(t) = identity {
                    p.pool.give(t);
                }
                // Block inputs die here, unless they are a tap the laterals still read.
                if !taps.iter().any(|t| t.same_buffer(&x)) {
                    p.pool.give(x);
                }
                x = y;
            }
            taps.push(x.clone());
        }

        // Laterals E^k = Conv3×3(C_k).
        p.stage("laterals");
        let mut e = Vec::new();
        for (lateral, tap) in self.laterals.iter().zip(&taps) {
            e.push(p.conv(lateral, &[tap], None, "E")?);
        }
        for t in taps {
            p.pool.give(t);
        }

        // AffineNet decoder. Output maps are allocated outside the pool: they outlive the plan.
        p.stage("decoder");
        let dec = &self.decoder;
        let u = p.upsample(&e[4])?;
        let mut d_prime = p.conv(&dec.up[4], &[&u], None, "D4")?;
        p.pool.give(u);
        let mut uv = vec![p.output_conv(&dec.head[4], &d_prime, None, "I4")?];
        for i in (0..4).rev() {
            let prev = uv.last().expect("coarser level first").clone();
            // The affine connection: sample E^{i+1} where I^{i+1} puts the surface, then Up.
            let sh = prev.shape();
            let sampled = p
                .pool
                .take(Shape::new(batch, e[i].shape().c, sh.h, sh.w), "A")?;
            p.rec.label(&format!("affine A{i}"));
            grid_sample_uv(&mut p.rec, &e[i], &prev, &sampled)?;
            let a = p.upsample(&sampled)?;
            p.pool.give(sampled);
            let ud = p.upsample(&d_prime)?;
            p.pool.give(d_prime);
            let d = p.conv(&dec.up[i], &[&ud], None, "D")?;
            p.pool.give(ud);
            let ui = p.upsample(&prev)?;
            // D'^i reads the concatenation [A^i, D^i, Up(I^{i+1})] in place.
            d_prime = p.conv(&dec.fuse[i], &[&a, &d, &ui], None, "D'")?;
            for t in [a, d, ui] {
                p.pool.give(t);
            }
            uv.push(p.output_conv(&dec.head[i], &d_prime, None, "uv")?);
        }
        p.pool.give(d_prime);
        uv.reverse();

        // SRNet: SRCNN 9-5-5, residual to its input when configured.
        p.stage("srnet");
        let s1 = p.conv(&self.srnet.conv1, &[&uv[0]], None, "sr1")?;
        let s2 = p.conv(&self.srnet.conv2, &[&s1], None, "sr2")?;
        let residual = self.config.sr_residual.then_some(&uv[0]);
        let sr = p.output_conv(&self.srnet.conv3, &s2, residual, "sr")?;
        p.pool.give(s1);
        p.pool.give(s2);

        let Planner {
            rec,
            pool,
            mut macs,
            counted,
        } = p;
        macs.close(counted);
        let activation_bytes = pool.bytes();
        let recording = rec.finish()?;
        Ok(Forward {
            batch,
            input,
            uv,
            sr,
            macs,
            activation_bytes,
            recording,
            _buffers: pool.owned,
        })
    }
}

/// The state of recording one forward: dispatches, buffers and the work counted per part.
struct Planner<'a> {
    rec: Recorder<'a>,
    pool: TensorPool<'a>,
    macs: MacCount,
    counted: u64,
}

impl MacCount {
    fn close(&mut self, counted: u64) {
        if let Some(last) = self.parts.last_mut() {
            last.1 = counted;
        }
    }
}

impl Planner<'_> {
    fn stage(&mut self, name: &str) {
        self.macs.close(self.counted);
        self.counted = 0;
        self.macs.parts.push((name.to_string(), 0));
        self.rec.stage(name);
    }

    fn record(
        &mut self,
        layer: &Conv2d,
        inputs: &[&Tensor],
        residual: Option<&Tensor>,
        out: &Tensor,
        label: &str,
    ) -> Result<()> {
        let i = inputs[0].shape();
        let d = layer.desc();
        // Profiles name the dispatch by the tensor it writes and its shape.
        self.rec.label(&format!(
            "{label} {}x{} {}->{} @{}",
            d.kernel, d.kernel, d.cin, d.cout, i.h
        ));
        layer.record(&mut self.rec, inputs, residual, out)?;
        self.counted += layer.desc().macs(i.n, i.h, i.w);
        Ok(())
    }

    fn conv(
        &mut self,
        layer: &Conv2d,
        inputs: &[&Tensor],
        residual: Option<&Tensor>,
        label: &str,
    ) -> Result<Tensor> {
        let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
        let out = self.pool.take(layer.output_shape(&shapes)?, label)?;
        self.record(layer, inputs, residual, &out, label)?;
        Ok(out)
    }

    /// A conv whose output is a result of the forward, never recycled.
    fn output_conv(
        &mut self,
        layer: &Conv2d,
        input: &Tensor,
        residual: Option<&Tensor>,
        label: &str,
    ) -> Result<Tensor> {
        let out = Tensor::empty(self.pool.ctx, layer.output_shape(&[input.shape()])?, label)?;
        self.record(layer, &[input], residual, &out, label)?;
        Ok(out)
    }

    fn optional_conv(&mut self, layer: Option<&Conv2d>, x: &Tensor) -> Result<Option<Tensor>> {
        layer
            .map(|l| self.conv(l, &[x], None, "downsample"))
            .transpose()
    }

    fn upsample(&mut self, t: &Tensor) -> Result<Tensor> {
        let sh = t.shape();
        let out = self
            .pool
            .take(Shape::new(sh.n, sh.c, 2 * sh.h, 2 * sh.w), "up")?;
        self.rec.label(&format!("upsample {}x{}", sh.c, sh.h));
        upsample_bilinear2x(&mut self.rec, t, &out)?;
        Ok(out)
    }
}

impl Forward {
    pub fn dispatch_count(&self) -> usize {
        self.recording.dispatch_count()
    }

    /// Uploads `image` ([batch, 3, S, S], normalised) and submits the recorded forward.
    pub fn submit(&self, ctx: &GpuContext, image: &[f32]) -> Result<()> {
        self.input.upload(ctx, image)?;
        self.recording.submit(ctx)
    }

    /// Submits the recorded forward on whatever `self.input` holds now: for callers that
    /// write the input on the GPU (pre-processing kernels) instead of uploading it.
    pub fn submit_resident(&self, ctx: &GpuContext) -> Result<()> {
        self.recording.submit(ctx)
    }

    /// Runs the forward and waits for it.
    pub fn run(&self, ctx: &GpuContext, image: &[f32]) -> Result<()> {
        self.submit(ctx, image)?;
        ctx.wait()
    }

    /// Runs the recorded forward dispatch by dispatch (one submission each, on whatever the
    /// input holds) and returns each dispatch's wall time: where a frame's time goes.
    pub fn profile(&self, ctx: &GpuContext) -> Result<Vec<crate::gpu::DispatchTime>> {
        self.recording.profile(ctx)
    }

    /// Per-part GPU milliseconds of the last run, where the adapter has timestamps.
    pub fn stage_times(&self, ctx: &GpuContext) -> Result<Option<Vec<(String, f64)>>> {
        self.recording.stage_times(ctx)
    }

    /// Downloads every output with one readback.
    pub fn outputs(&self, ctx: &GpuContext) -> Result<Outputs> {
        let mut tensors: Vec<&Tensor> = self.uv.iter().collect();
        tensors.push(&self.sr);
        let mut data = download_many(ctx, &tensors)?;
        let sr = crate::cpu::HostTensor::new(self.sr.shape(), data.pop().expect("sr"));
        let uv = self
            .uv
            .iter()
            .zip(data)
            .map(|(t, d)| crate::cpu::HostTensor::new(t.shape(), d))
            .collect();
        Ok(Outputs { uv, sr })
    }
}
