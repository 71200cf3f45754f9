//! The training loop: data on the GPU, augmentation, forward, the paper's losses, backward and
//! Adam, all recorded once and replayed every step as one submission; checkpoints that resume
//! exactly; validation in millimetres.
//!
//! A step: the loader's batch is copied into fixed staging buffers, the augmentation draws its
//! per-sample parameters, the learning rate of the step is written to the optimiser's hyper
//! buffer, and the batch's preparation and the recorded step run as one submission. The only
//! readback is the loss terms (a few floats). The loader's worker decodes (or renders) the
//! next batches meanwhile, and the next batch is written to the staging buffers while the step
//! runs, so a step waits for no loading, only for its batch's preparation kernels.
//!
//! Exact resume: the data order of every epoch follows from the seed, the augmentation's RNG
//! state, the optimiser's moments, the BN running statistics and the step are all in the
//! checkpoint, and every kernel is deterministic (no float atomics), so an interrupted and
//! resumed run computes bit for bit what an uninterrupted one does.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use crate::cpu::Rng;
use crate::data::{
    DataSpec, Dataset, LoadTiming, Loader, LoaderOptions, SampleSource, UploadPlan, UploadTargets,
};
use crate::error::{Error, Result};
use crate::gpu::recorder::DispatchTime;
use crate::gpu::{submit_all, GpuContext, Recorder, Recording, Shape, Tensor};
use crate::hand::{FineHand, HandModel, UvSampler};
use crate::model::weights::Weights;
use crate::ops::activation_grad::copy;
use crate::ops::batch_norm_train::BnMode;
use crate::ops::conv2d::{Activation, Conv2d, Conv2dDesc, Conv2dParams};
use crate::synth::live::LiveSource;
use crate::synth::{Assets, PhotoLibrary, SynthConfig};
use crate::train::augment::{AugmentConfig, Augmenter};
use crate::train::checkpoint::{
    read_checkpoint, write_checkpoint, ResumePoint, RunIdentity, CHECKPOINT_FILE, EMA_WEIGHTS_FILE,
    SNAPSHOT_DIR, WEIGHTS_FILE,
};
use crate::train::log::{
    plot_log, read_log, write_log, LogLine, StepLog, ValLog, LOG_FILE, PLOT_FILE,
};
use crate::train::loss::{LossWeights, UvLoss, TERMS_PER_LEVEL, TERM_NAMES};
use crate::train::net::{Stage, TrainNet};
use crate::train::optim::{cosine_lr, Adam, AdamConfig};
use crate::train::tape::{Grads, Tape};

/// Everything a run is configured by (`i2uv train`'s arguments).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub stage: Stage,
    /// A dataset directory, or `synth:SEED:COUNT` (rendered in the process).
    pub data: DataSpec,
    /// Photographs for the backgrounds of `synth:` data (`i2uv synth --backgrounds`); a dataset
    /// directory has its backgrounds rendered in already.
    pub backgrounds: Option<PathBuf>,
    /// Share of `synth:` samples on a photograph when `backgrounds` is given.
    pub photo_rate: f64,
    /// Share of `synth:` poses from the synergy sampler, the rest named gestures; `None`: the
    /// renderer's default ([`crate::hand::DEFAULT_SYNERGY_RATE`]).
    pub synergy_rate: Option<f64>,
    /// `synth:` data only: the share with skin behind the hand; `None` keeps the renderer's
    /// default ([`crate::synth::DEFAULT_DISTRACTOR_RATE`]).
    pub distractor_rate: Option<f64>,
    /// `synth:` data only: the share of crops past the photo's edge; `None`: none.
    pub edge_rate: Option<f64>,
    pub val: Option<PathBuf>,
    /// Validation samples used each epoch (the first ones of `val`).
    pub val_limit: usize,
    pub epochs: u64,
    pub batch: usize,
    pub lr: f32,
    /// The cosine schedule's floor, as a fraction of `lr`.
    pub min_lr_ratio: f32,
    /// Warm-up steps (linear from 0).
    pub warmup: u64,
    pub weight_decay: f32,
    pub ema: Option<f32>,
    pub loss: LossWeights,
    /// None: no augmentation.
    pub augment: Option<AugmentConfig>,
    pub seed: u64,
    pub out: PathBuf,
    /// Steps between checkpoints (an epoch's end always writes one).
    pub checkpoint_every: u64,
    /// Stop after this many steps in this invocation (the run can be resumed).
    pub max_steps: Option<u64>,
    /// Also validate every this many steps (besides each epoch's end).
    pub val_every: Option<u64>,
    /// Keep a copy of the weights (the EMA weights with `ema`) every this many steps, in
    /// `snapshots/step-NNNNNN.safetensors`, for averaging along the run (`i2uv convert A B ...`).
    pub snapshot_every: Option<u64>,
    /// Stop at the first step end after this much wall time in this invocation, with a
    /// checkpoint (the run can be resumed).
    pub time_limit: Option<std::time::Duration>,
    /// Batches the loader decodes ahead on its worker thread; above 0 the next batch is also
    /// written to the GPU while the current step runs. 0: read, decode and write at the start
    /// of each step, nothing overlapping (for measuring). The batches are the same either way.
    pub prefetch: usize,
}

/// The staging buffers' state between steps.
enum Staged {
    /// Nothing uploaded ahead: the step loads its batch.
    Empty,
    /// The next step's batch is in the staging buffers.
    Ready,
    /// Uploading ahead failed; the next step reports it.
    Failed(Error),
}

/// The fixed buffers the loader's batches are copied into (recordings bind these).
struct Staging {
    image: Tensor,
    uv: Vec<Tensor>,
    vertices: Tensor,
    uv_fine: Option<Tensor>,
    vertices_fine: Option<Tensor>,
}

pub struct Trainer<'a> {
    ctx: &'a GpuContext,
    pub net: TrainNet,
    pub opts: TrainOptions,
    model: HandModel,
    adam: Adam,
    loader: Loader,
    augmenter: Augmenter,
    /// The staged batch, planned once: the loader writes each batch here, augmentation reads it.
    _staging: Staging,
    upload: UploadPlan,
    staged: Staged,
    terms: Tensor,
    term_names: Vec<String>,
    term_weights: Vec<f32>,
    /// Prepared before the step: SRNet's input from one of the paper's two sources.
    sources: Vec<Recording>,
    augment: Recording,
    step_recording: Recording,
    pub step: u64,
    rng: Rng,
    pub steps_per_epoch: u64,
    /// Multiply-adds of one training step per sample (forward, and both conv gradients).
    pub macs_per_sample: u64,
    pub activation_bytes: u64,
    _keep: Vec<Tensor>,
    _losses: Vec<UvLoss>,
    _blur: Option<Conv2d>,
}

fn gaussian_blur(ctx: &GpuContext, kernel: usize, sigma: f64) -> Result<Conv2d> {
    let k = kernel;
    let r = (k / 2) as f64;
    let g: Vec<f64> = (0..k)
        .map(|i| (-((i as f64 - r).powi(2)) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = g.iter().sum();
    let mut w = vec![0.0f32; 3 * 3 * k * k];
    for c in 0..3 {
        for y in 0..k {
            for x in 0..k {
                w[((c * 3 + c) * k + y) * k + x] = (g[y] * g[x] / (sum * sum)) as f32;
            }
        }
    }
    let desc = Conv2dDesc {
        cin: 3,
        cout: 3,
        kernel: k,
        stride: 1,
        pad: k / 2,
    };
    Conv2d::new(
        ctx,
        &Conv2dParams::with_bias(desc, w, None, Activation::None),
    )
}

/// One step run dispatch by dispatch ([`Trainer::profile_step`]).
pub struct StepProfile {
    /// The loader's times for the profiled step's batch.
    pub load: LoadTiming,
    /// Each dispatch's time, in order: the batch's preparation (stage `loader`), augmentation,
    /// SR source, the step.
    pub dispatches: Vec<DispatchTime>,
}

/// What planning a stage's step needs.
struct Setup<'s, 'a> {
    ctx: &'a GpuContext,
    net: &'s TrainNet,
    model: &'s HandModel,
    fine: &'s FineHand,
    loader: &'s Loader,
    augmenter: &'s Augmenter,
    staging: &'s Staging,
    weights: LossWeights,
}

/// A stage's recorded step (before the optimiser is appended) and what it keeps alive.
struct Plan<'a> {
    augment: Recorder<'a>,
    sources: Vec<Recording>,
    step: Recorder<'a>,
    graph: StepGraph,
    keep: Vec<Tensor>,
    blur: Option<Conv2d>,
}

/// What recording a step's forward, losses and backward left: the tape, the loss terms and
/// the buffers the recording uses. The optimiser is not part of it.
pub struct StepGraph {
    pub tape: Tape,
    /// The supervised maps on the tape (I^0..I^4, or SRNet's output).
    pub outputs: Vec<crate::train::tape::Act>,
    /// The gradient of the total loss w.r.t. each supervised output (after the backward).
    pub output_grads: Vec<Tensor>,
    /// The unweighted loss terms, [`TERMS_PER_LEVEL`] per supervised map ([`TERM_NAMES`]).
    pub terms: Tensor,
    pub term_names: Vec<String>,
    pub term_weights: Vec<f32>,
    pub grads_bytes: u64,
    pub keep: Vec<Tensor>,
    pub losses: Vec<UvLoss>,
}

impl StepGraph {
    /// The weighted total of downloaded `terms`.
    pub fn total(&self, terms: &[f32]) -> f32 {
        self.term_weights
            .iter()
            .zip(terms)
            .map(|(w, v)| w * v)
            .sum()
    }
}

fn term_names(w: LossWeights, tag: &str, names: &mut Vec<String>, weights: &mut Vec<f32>) {
    for (n, w) in TERM_NAMES.into_iter().zip(w.as_array()) {
        names.push(format!("{n}{tag}"));
        weights.push(w);
    }
}

/// Records the AffineNet step on fixed buffers: forward from `image`, the losses of I^0..I^3
/// (equal weights) against `gt_uv[l]` under `masks[l]` and `gt_vertices`, and the backward.
/// `regressor` is the template's keypoint regressor [J, V] (E_joints).
#[allow(clippy::too_many_arguments)]
pub fn record_affine_step(
    rec: &mut Recorder,
    net: &TrainNet,
    template: &crate::hand::TemplateMesh,
    regressor: &[f32],
    masks: &[&Tensor],
    image: &Tensor,
    gt_uv: &[Tensor],
    gt_vertices: &Tensor,
    weights: LossWeights,
    bn_mode: BnMode,
) -> Result<StepGraph> {
    let ctx = rec.ctx();
    let batch = image.shape().n;
    let size = image.shape().h;
    let mut t = Tape::new(bn_mode);
    let input = t.input(image);
    rec.stage("forward");
    let uv = net.record_affine(rec, &mut t, input)?;
    rec.stage("loss");
    let terms = Tensor::empty(ctx, Shape::new(1, 4 * TERMS_PER_LEVEL, 1, 1), "loss terms")?;
    let mut grads = Grads::new(ctx, &t);
    let (mut names, mut term_w, mut losses) = (Vec::new(), Vec::new(), Vec::new());
    let mut output_grads = Vec::new();
    for (l, &level) in uv.iter().take(4).enumerate() {
        let sampler = UvSampler::new(template, size >> l)?;
        let loss =
            UvLoss::new(ctx, masks[l], &sampler, weights, batch)?.with_regressor(ctx, regressor)?;
        let (g, acc) = grads.seed(&t, level)?;
        loss.record(
            rec,
            t.get(level),
            &gt_uv[l],
            gt_vertices,
            &g,
            acc,
            &terms,
            l,
        )?;
        output_grads.push(g);
        losses.push(loss);
        term_names(weights, &l.to_string(), &mut names, &mut term_w);
    }
    rec.stage("backward");
    net.record_backward(rec, &t, &mut grads)?;
    Ok(StepGraph {
        tape: t,
        outputs: uv,
        output_grads,
        terms,
        term_names: names,
        term_weights: term_w,
        grads_bytes: grads.bytes(),
        keep: grads.into_buffers(),
        losses,
    })
}

/// Records the SRNet step: forward from `input`, E_UV_SR + E_verts_SR against the fine map
/// `gt_fine` (under `mask`) and the fine vertices `gt_vertices`, and the backward.
/// `regressor` is the fine mesh's keypoint regressor [J, V] (E_joints).
#[allow(clippy::too_many_arguments)]
pub fn record_sr_step(
    rec: &mut Recorder,
    net: &TrainNet,
    fine: &crate::hand::TemplateMesh,
    regressor: &[f32],
    mask: &Tensor,
    input: &Tensor,
    gt_fine: &Tensor,
    gt_vertices: &Tensor,
    weights: LossWeights,
) -> Result<StepGraph> {
    let ctx = rec.ctx();
    let batch = input.shape().n;
    let mut t = Tape::new(BnMode::Train);
    let x = t.input(input);
    rec.stage("forward");
    let out = net.record_sr(rec, &mut t, x)?;
    rec.stage("loss");
    let terms = Tensor::empty(ctx, Shape::new(1, TERMS_PER_LEVEL, 1, 1), "loss terms")?;
    let mut grads = Grads::new(ctx, &t);
    let sampler = UvSampler::new(fine, input.shape().h)?;
    // SRNet's loss has no gradient term (paper §3.3).
    let w = LossWeights {
        grad: 0.0,
        ..weights
    };
    let loss = UvLoss::new(ctx, mask, &sampler, w, batch)?.with_regressor(ctx, regressor)?;
    let (g, acc) = grads.seed(&t, out)?;
    loss.record(rec, t.get(out), gt_fine, gt_vertices, &g, acc, &terms, 0)?;
    let (mut names, mut term_w) = (Vec::new(), Vec::new());
    term_names(w, "_sr", &mut names, &mut term_w);
    rec.stage("backward");
    net.record_backward(rec, &t, &mut grads)?;
    Ok(StepGraph {
        tape: t,
        outputs: vec![out],
        output_grads: vec![g],
        terms,
        term_names: names,
        term_weights: term_w,
        grads_bytes: grads.bytes(),
        keep: grads.into_buffers(),
        losses: vec![loss],
    })
}

impl<'a> Setup<'_, 'a> {
    /// Augmentation of the staged batch, then the AffineNet step.
    fn plan_affine(&self, gt_vertices: &Tensor) -> Result<Plan<'a>> {
        let (ctx, st) = (self.ctx, self.staging);
        let mut aug = Recorder::new(ctx);
        let image = Tensor::empty(ctx, st.image.shape(), "image")?;
        self.augmenter.record_image(&mut aug, &st.image, &image)?;
        self.augmenter
            .record_positions(&mut aug, &st.vertices, gt_vertices)?;
        let mut gt_uv = Vec::new();
        for src in &st.uv {
            let dst = Tensor::empty(ctx, src.shape(), "gt uv")?;
            self.augmenter.record_positions(&mut aug, src, &dst)?;
            gt_uv.push(dst);
        }
        let masks: Vec<&Tensor> = (0..4).map(|l| self.loader.uv_mask(l)).collect();
        let mut step = Recorder::new(ctx);
        let graph = record_affine_step(
            &mut step,
            self.net,
            &self.model.template,
            &self.model.rig.regressor,
            &masks,
            &image,
            &gt_uv,
            gt_vertices,
            self.weights,
            BnMode::Train,
        )?;
        let mut keep = vec![image];
        keep.extend(gt_uv);
        Ok(Plan {
            augment: aug,
            sources: Vec::new(),
            step,
            graph,
            keep,
            blur: None,
        })
    }

    /// Augmentation, SRNet's input from one of the paper's two sources (the coarse mesh's UV
    /// map; a Gaussian-smoothed fine map, standing in for a blurry prediction), then the step.
    fn plan_sr(&self, data: &DataSpec) -> Result<Plan<'a>> {
        let (ctx, st) = (self.ctx, self.staging);
        let (uv_fine, v_fine) = match (&st.uv_fine, &st.vertices_fine) {
            (Some(u), Some(v)) => (u, v),
            _ => {
                return Err(Error::InvalidArgument(format!(
                    "{data}: the sr stage needs a dataset with fine vertices"
                )))
            }
        };
        let mask = self
            .loader
            .uv_mask_fine()
            .ok_or_else(|| Error::InvalidArgument("the sr stage needs the fine UV mask".into()))?;
        let mut aug = Recorder::new(ctx);
        let coarse = Tensor::empty(ctx, st.uv[0].shape(), "sr coarse source")?;
        let gt_fine = Tensor::empty(ctx, uv_fine.shape(), "gt uv fine")?;
        let gt_vfine = Tensor::empty(ctx, v_fine.shape(), "gt fine vertices")?;
        self.augmenter
            .record_positions(&mut aug, &st.uv[0], &coarse)?;
        self.augmenter
            .record_positions(&mut aug, uv_fine, &gt_fine)?;
        self.augmenter
            .record_positions(&mut aug, v_fine, &gt_vfine)?;
        let sr_in = Tensor::empty(ctx, coarse.shape(), "sr input")?;
        let mut from_coarse = Recorder::new(ctx);
        copy(&mut from_coarse, &coarse, &sr_in)?;
        let blur = gaussian_blur(ctx, 5, 1.0)?;
        let mut from_smooth = Recorder::new(ctx);
        blur.record(&mut from_smooth, &[&gt_fine], None, &sr_in)?;
        let sources = vec![from_coarse.finish()?, from_smooth.finish()?];
        let mut step = Recorder::new(ctx);
        let graph = record_sr_step(
            &mut step,
            self.net,
            &self.fine.mesh,
            &self.fine.regressor(self.model),
            mask,
            &sr_in,
            &gt_fine,
            &gt_vfine,
            self.weights,
        )?;
        Ok(Plan {
            augment: aug,
            sources,
            step,
            graph,
            keep: vec![coarse, gt_fine, gt_vfine, sr_in],
            blur: Some(blur),
        })
    }
}

impl<'a> Trainer<'a> {
    /// Sets up a run from `weights` (initial or loaded) for `opts`; with `resume`, continues
    /// from `opts.out`'s checkpoint instead.
    pub fn new(
        ctx: &'a GpuContext,
        weights: &Weights,
        model: HandModel,
        opts: TrainOptions,
    ) -> Result<Self> {
        let config = weights.config.clone();
        let s = config.input_size;
        let b = opts.batch;
        let source: Box<dyn SampleSource> = match &opts.data {
            DataSpec::Dir(dir) => {
                if let Some(photos) = &opts.backgrounds {
                    return Err(Error::InvalidArgument(format!(
                        "--backgrounds {}: only synth: data is rendered during training; the dataset {} has its backgrounds already (give them to `i2uv synth` instead)",
                        photos.display(),
                        dir.display()
                    )));
                }
                let rendered = [
                    ("--synergy-rate", opts.synergy_rate, "poses"),
                    ("--distractor-rate", opts.distractor_rate, "pictures"),
                    ("--edge-rate", opts.edge_rate, "pictures"),
                ];
                for (flag, rate, what) in rendered {
                    if let Some(rate) = rate {
                        return Err(Error::InvalidArgument(format!(
                            "{flag} {rate}: only synth: data is rendered during training; the dataset {} has its {what} already (give the rate to `i2uv synth` instead)",
                            dir.display()
                        )));
                    }
                }
                Box::new(Arc::new(Dataset::open(dir)?))
            }
            // The network's S, the renderer's defaults, the run's hand. The renderer gets a
            // device of its own: on one device its submissions would queue behind the step's.
            &DataSpec::Synth { seed, count } => {
                let mut config = SynthConfig::new(seed, s);
                config.photo_rate = opts.photo_rate;
                if let Some(rate) = opts.synergy_rate {
                    config.synergy_rate = rate;
                }
                if let Some(rate) = opts.distractor_rate {
                    config.distractor_rate = rate;
                }
                if let Some(rate) = opts.edge_rate {
                    config.edge_rate = rate;
                }
                let photos = match &opts.backgrounds {
                    Some(dir) => Some(PhotoLibrary::open(dir)?),
                    None => None,
                };
                Box::new(LiveSource::new(
                    &GpuContext::new()?,
                    config,
                    Assets::new(model.clone())?,
                    photos,
                    count as usize,
                )?)
            }
        };
        let fine = FineHand::new(&model)?;
        let mut lo = LoaderOptions::new(b, s);
        lo.seed = opts.seed;
        lo.mirror_left = true;
        lo.prefetch = opts.prefetch;
        let loader = Loader::from_source(
            ctx,
            source,
            &model.template,
            (opts.stage == Stage::Sr).then_some(&fine.mesh),
            lo,
        )?;
        let steps_per_epoch = loader.batches_per_epoch() as u64;
        let net = TrainNet::new(ctx, weights)?;
        let params = net.parameters(opts.stage);
        let mut adam = Adam::new(
            ctx,
            AdamConfig {
                lr: opts.lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay: opts.weight_decay,
            },
            &params,
            opts.ema,
        )?;
        if opts.ema.is_some() {
            // The averaged weights are saved and validated with averaged running statistics.
            adam.track(ctx, &net.running_statistics(opts.stage))?;
        }
        let augmenter =
            Augmenter::new(ctx, b, s, opts.augment.unwrap_or_else(AugmentConfig::none))?;
        let v = model.template.vertex_count();
        let map = |r: usize, label: &str| Tensor::empty(ctx, Shape::new(b, 3, r, r), label);
        let sr = opts.stage == Stage::Sr;
        let fine_v = fine.mesh.vertex_count();
        let staging = Staging {
            image: Tensor::empty(ctx, Shape::new(b, 3, s, s), "staged image")?,
            uv: (0..4)
                .map(|l| map(s >> l, "staged uv"))
                .collect::<Result<Vec<_>>>()?,
            vertices: Tensor::empty(ctx, Shape::new(b, v, 3, 1), "staged vertices")?,
            uv_fine: if sr {
                Some(map(s, "staged uv fine")?)
            } else {
                None
            },
            vertices_fine: if sr {
                Some(Tensor::empty(
                    ctx,
                    Shape::new(b, fine_v, 3, 1),
                    "staged fine",
                )?)
            } else {
                None
            },
        };
        let upload = loader.plan_upload(
            ctx,
            UploadTargets {
                image: &staging.image,
                uv: &staging.uv,
                vertices: &staging.vertices,
                fine: staging.vertices_fine.as_ref().zip(staging.uv_fine.as_ref()),
            },
        )?;
        let gt_vertices = Tensor::empty(ctx, staging.vertices.shape(), "gt vertices")?;
        let setup = Setup {
            ctx,
            net: &net,
            model: &model,
            fine: &fine,
            loader: &loader,
            augmenter: &augmenter,
            staging: &staging,
            weights: opts.loss,
        };
        let mut plan = match opts.stage {
            Stage::Affine => setup.plan_affine(&gt_vertices)?,
            Stage::Sr => setup.plan_sr(&opts.data)?,
        };
        let graph = plan.graph;
        let mut rec = plan.step;
        rec.stage("optimiser");
        adam.record_step(&mut rec)?;
        net.record_pack(&mut rec, opts.stage)?;
        let macs_per_sample = net.step_macs(&graph.tape) / b as u64;
        let activation_bytes = graph.tape.activation_bytes() + graph.grads_bytes;
        plan.keep.extend(graph.tape.tensors);
        plan.keep.extend(graph.keep);
        plan.keep.push(gt_vertices);
        // The forward kernels read packed weights: pack what was uploaded.
        let mut pack = Recorder::new(ctx);
        net.record_pack(&mut pack, Stage::Affine)?;
        net.record_pack(&mut pack, Stage::Sr)?;
        pack.run()?;
        Ok(Self {
            ctx,
            net,
            rng: Rng::new(opts.seed ^ 0x05ee_da06),
            opts,
            model,
            adam,
            loader,
            augmenter,
            _staging: staging,
            upload,
            staged: Staged::Empty,
            terms: graph.terms,
            term_names: graph.term_names,
            term_weights: graph.term_weights,
            sources: plan.sources,
            augment: plan.augment.finish()?,
            step_recording: rec.finish()?,
            step: 0,
            steps_per_epoch,
            macs_per_sample,
            activation_bytes,
            _keep: plan.keep,
            _losses: graph.losses,
            _blur: plan.blur,
        })
    }

    /// Where the samples come from, as the loader names them (with the backgrounds of
    /// `synth:` data).
    pub fn data_name(&self) -> &str {
        self.loader.source_name()
    }

    pub fn total_steps(&self) -> u64 {
        self.opts.epochs * self.steps_per_epoch
    }

    pub fn epoch(&self) -> u64 {
        self.step / self.steps_per_epoch.max(1)
    }

    fn lr_at(&self, step: u64) -> f32 {
        let total = self.total_steps().max(1);
        let warmup = self.opts.warmup.min(total / 2);
        cosine_lr(
            step,
            total,
            warmup,
            self.opts.lr,
            self.opts.lr * self.opts.min_lr_ratio,
        )
    }

    /// Runs one training step; returns its log line.
    pub fn train_step(&mut self) -> Result<StepLog> {
        let start = Instant::now();
        let lr = self.prepare_step()?;
        let mut chain: Vec<&Recording> = vec![self.upload.recording(), &self.augment];
        if !self.sources.is_empty() {
            chain.push(&self.sources[(self.step % self.sources.len() as u64) as usize]);
        }
        chain.push(&self.step_recording);
        submit_all(self.ctx, &chain)?;
        self.stage_next();
        self.finish_step(start, lr)
    }

    /// Like [`Trainer::train_step`], but every dispatch of the step runs on its own and is
    /// timed (`i2uv bench train`): the batch's preparation (stage `loader`), augmentation, SR
    /// source, then the step.
    pub fn profile_step(&mut self) -> Result<StepProfile> {
        let start = Instant::now();
        let lr = self.prepare_step()?;
        let load = self.loader.timing();
        self.ctx.wait()?;
        let mut times = self.upload.recording().profile(self.ctx)?;
        times.extend(self.augment.profile(self.ctx)?);
        if !self.sources.is_empty() {
            let source = &self.sources[(self.step % self.sources.len() as u64) as usize];
            times.extend(source.profile(self.ctx)?);
        }
        times.extend(self.step_recording.profile(self.ctx)?);
        self.stage_next();
        self.finish_step(start, lr)?;
        Ok(StepProfile {
            load,
            dispatches: times,
        })
    }

    /// The loader's times for the batch written last: during the last step with prefetch
    /// (the next step's batch), at its start without.
    pub fn load_timing(&self) -> LoadTiming {
        self.loader.timing()
    }

    /// With prefetch, writes the next batch into the staging buffers while the step just
    /// submitted runs: the writes reach the GPU at the next submission, after this one has
    /// read them, and the next step's submission begins with their preparation. An error
    /// waits for the next step.
    fn stage_next(&mut self) {
        if self.opts.prefetch > 0 {
            self.staged = match self.loader.write_batch(self.ctx, &self.upload) {
                Ok(_) => Staged::Ready,
                Err(e) => Staged::Failed(e),
            };
        }
    }

    /// Writes the next batch into the staging buffers (unless it is there already), draws the
    /// augmentation and sets the optimiser's step; returns the step's learning rate.
    fn prepare_step(&mut self) -> Result<f32> {
        match std::mem::replace(&mut self.staged, Staged::Empty) {
            Staged::Ready => {}
            Staged::Failed(e) => return Err(e),
            // Straight into the staging buffers the step's recording reads.
            Staged::Empty => {
                self.loader.write_batch(self.ctx, &self.upload)?;
            }
        }
        if self.opts.augment.is_some() {
            self.augmenter.draw(self.ctx, &mut self.rng)?;
        } else {
            self.augmenter.set_identity(self.ctx)?;
        }
        let lr = self.lr_at(self.step + 1);
        self.adam.set_step(self.ctx, self.step + 1, lr)?;
        Ok(lr)
    }

    /// Reads the loss terms of the step just submitted and advances the step counter.
    fn finish_step(&mut self, start: Instant, lr: f32) -> Result<StepLog> {
        let values = self.terms.download(self.ctx)?;
        let epoch = self.epoch();
        self.step += 1;
        let mut terms = BTreeMap::new();
        let mut loss = 0.0;
        for ((name, w), v) in self.term_names.iter().zip(&self.term_weights).zip(&values) {
            terms.insert(name.clone(), *v);
            loss += w * v;
        }
        if !loss.is_finite() {
            return Err(Error::InvalidArgument(format!(
                "the loss is not finite at step {} (terms {terms:?}): lower --lr",
                self.step
            )));
        }
        Ok(StepLog {
            step: self.step,
            epoch,
            lr,
            loss,
            terms,
            samples_per_s: (self.opts.batch as f64 / start.elapsed().as_secs_f64()) as f32,
        })
    }

    /// The current weights (`ema`: the moving average, when the run keeps one).
    pub fn weights(&self, ema: bool) -> Result<Weights> {
        let mut w = self.net.to_weights(self.ctx)?;
        if ema {
            for (name, p) in w.params.iter_mut() {
                if let Some(t) = self.adam.ema(name) {
                    p.data = t.download(self.ctx)?;
                }
            }
        }
        w.config.template = self.model.template.layout_hash();
        Ok(w)
    }

    /// PA-MPJPE / PA-MPVPE (mm) on the first `val_limit` samples of `val`.
    pub fn validate(&self, val: &Path) -> Result<ValLog> {
        let weights = self.weights(self.opts.ema.is_some())?;
        let mut samples = crate::eval::driver::read_dataset(val)?;
        samples.truncate(self.opts.val_limit.max(1));
        let mut rec = crate::infer::HandReconstructor::builder(self.ctx, &weights)
            .model(self.model.clone())
            .build()?;
        let (report, _) = crate::eval::driver::evaluate(&mut rec, &samples, 8, |_| {})?;
        Ok(ValLog {
            step: self.step,
            epoch: self.epoch(),
            samples: samples.len(),
            pa_mpjpe_mm: report.joints_pa.mean_mm,
            pa_mpvpe_mm: report.mesh_pa.map_or(f64::NAN, |m| m.mean_mm),
        })
    }

    /// Writes the checkpoint (weights, optimiser state, step, RNG) and the weights files, each
    /// atomically.
    pub fn save_checkpoint(&self) -> Result<()> {
        let dir = &self.opts.out;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let weights = self.weights(false)?;
        let resume = ResumePoint {
            step: self.step,
            rng: self.rng.state(),
            run: self.run_identity(),
        };
        write_checkpoint(
            &dir.join(CHECKPOINT_FILE),
            &weights,
            self.adam.state(self.ctx)?,
            &resume,
        )?;
        weights.save(&dir.join(WEIGHTS_FILE), false)?;
        if self.opts.ema.is_some() {
            self.weights(true)?
                .save(&dir.join(EMA_WEIGHTS_FILE), false)?;
        }
        Ok(())
    }

    /// Writes the weights that are validated (the EMA weights with `--ema`) to
    /// `snapshots/step-NNNNNN.safetensors`, atomically; returns the path.
    pub fn save_snapshot(&self) -> Result<PathBuf> {
        let dir = self.opts.out.join(SNAPSHOT_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let path = dir.join(format!("step-{:06}.safetensors", self.step));
        self.weights(self.opts.ema.is_some())?.save(&path, false)?;
        Ok(path)
    }

    fn run_identity(&self) -> RunIdentity {
        RunIdentity {
            stage: self.opts.stage,
            batch: self.opts.batch,
            seed: self.opts.seed,
        }
    }

    /// Restores a checkpoint written by [`Self::save_checkpoint`] with the same options.
    pub fn resume(&mut self, path: &Path) -> Result<()> {
        let checkpoint = read_checkpoint(path, &self.net.config, &self.run_identity())?;
        self.net.load_tensors(self.ctx, &checkpoint.tensors)?;
        self.adam.load_state(self.ctx, &checkpoint.optimizer)?;
        let mut pack = Recorder::new(self.ctx);
        self.net.record_pack(&mut pack, Stage::Affine)?;
        self.net.record_pack(&mut pack, Stage::Sr)?;
        pack.run()?;
        self.loader.skip_batches(checkpoint.resume.step)?;
        self.step = checkpoint.resume.step;
        self.rng = Rng::from_state(checkpoint.resume.rng);
        Ok(())
    }
}

/// What [`Trainer::run`] reports as it goes.
pub enum Event<'e> {
    Step(&'e StepLog),
    Val(&'e ValLog),
    Checkpoint(u64),
}

impl Trainer<'_> {
    /// Trains until `epochs` are done (or `max_steps` more steps were taken, or `time_limit`
    /// passed): logs every step
    /// to `log.jsonl`, validates at each epoch's end, checkpoints every `checkpoint_every` steps
    /// and at each epoch's end, and redraws the loss plot at each checkpoint.
    pub fn run(&mut self, mut on_event: impl FnMut(Event)) -> Result<()> {
        let dir = self.opts.out.clone();
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let log_path = dir.join(LOG_FILE);
        let mut lines = read_log(&log_path)?;
        // A resumed run forgets what the interrupted one logged after its checkpoint.
        lines.retain(|l| match l {
            LogLine::Step(s) => s.step <= self.step,
            LogLine::Val { val } => val.step <= self.step,
        });
        write_log(&log_path, &lines)?;
        let total = self.total_steps();
        let stop = self
            .opts
            .max_steps
            .map_or(total, |m| (self.step + m).min(total));
        let mut since_checkpoint = 0;
        let started = std::time::Instant::now();
        while self.step < stop {
            let log = self.train_step()?;
            let out_of_time = self
                .opts
                .time_limit
                .is_some_and(|limit| started.elapsed() >= limit);
            on_event(Event::Step(&log));
            lines.push(LogLine::Step(log));
            since_checkpoint += 1;
            let epoch_end = self.step % self.steps_per_epoch == 0;
            let val_due = self
                .opts
                .val_every
                .is_some_and(|n| n > 0 && self.step % n == 0);
            if epoch_end || val_due {
                if let Some(val) = self.opts.val.clone() {
                    let v = self.validate(&val)?;
                    on_event(Event::Val(&v));
                    lines.push(LogLine::Val { val: v });
                }
            }
            if self
                .opts
                .snapshot_every
                .is_some_and(|n| n > 0 && self.step % n == 0)
            {
                self.save_snapshot()?;
            }
            if epoch_end
                || since_checkpoint >= self.opts.checkpoint_every
                || self.step == stop
                || out_of_time
            {
                write_log(&log_path, &lines)?;
                self.save_checkpoint()?;
                plot_log(&dir.join(PLOT_FILE), &lines)?;
                on_event(Event::Checkpoint(self.step));
                since_checkpoint = 0;
            }
            if out_of_time {
                break;
            }
        }
        Ok(())
    }
}
