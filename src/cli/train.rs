//! `i2uv train` and `i2uv gradcheck`.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;

use crate::cpu::Rng;
use crate::data::{DataSpec, DEFAULT_PREFETCH};
use crate::gpu::GpuContext;
use crate::gradcheck::{format_table, GradCheckRow};
use crate::hand::HandModel;
use crate::model::{ModelConfig, Weights};
use crate::synth::DEFAULT_PHOTO_RATE;
use crate::train::augment::AugmentConfig;
use crate::train::checkpoint::CHECKPOINT_FILE;
use crate::train::loss::{LossWeights, TERM_NAMES};
use crate::train::net::Stage;
use crate::train::trainer::{Event, TrainOptions, Trainer};

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// `small` or `paper` (ignored with --weights: the file's configuration is used; with
    /// --resume, the run's, or the checkpoint is refused).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Base width of the ResNet (the configuration's is 64; with --resume, pass it again); a
    /// narrower backbone does fewer operations per sample.
    #[arg(long)]
    pub backbone_width: Option<usize>,
    /// Start from these weights instead of a fresh initialisation (e.g. the affine run's, for
    /// `--stage sr`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Training data: a dataset directory (`i2uv synth`), or `synth:SEED[:COUNT]` to render the
    /// samples in this process as they are needed, COUNT per epoch (default 10000).
    #[arg(long)]
    pub data: DataSpec,
    /// Photographs (every JPEG or PNG below DIR) for the backgrounds of `synth:` data, as
    /// `i2uv synth --backgrounds` uses them; `python/fetch_backgrounds.py` fills such a folder.
    #[arg(long, value_name = "DIR")]
    pub backgrounds: Option<PathBuf>,
    /// Share of `synth:` samples on a photograph when --backgrounds is given.
    #[arg(long, default_value_t = DEFAULT_PHOTO_RATE)]
    pub photo_rate: f64,
    /// Share of `synth:` poses from the synergy sampler; the rest are named gestures
    /// [default: `i2uv synth`'s, 0.45]; refused with a dataset directory.
    #[arg(long)]
    pub synergy_rate: Option<f64>,
    /// Share of `synth:` samples with skin behind the hand [default: `i2uv synth`'s, 0.35];
    /// refused with a dataset directory.
    #[arg(long)]
    pub distractor_rate: Option<f64>,
    /// Share of `synth:` crops that run past the photo's edge, black beyond it [default:
    /// `i2uv synth`'s, 0]; refused with a dataset directory.
    #[arg(long)]
    pub edge_rate: Option<f64>,
    /// Held-out dataset, validated (PA-MPJPE / PA-MPVPE) at each epoch's end.
    #[arg(long)]
    pub val: Option<PathBuf>,
    /// Also validate every N steps, not only at each epoch's end.
    #[arg(long)]
    pub val_every: Option<u64>,
    /// Validation samples used (the first ones).
    #[arg(long, default_value_t = 200)]
    pub val_limit: usize,
    /// `affine` (encoder + AffineNet) or `sr` (SRNet).
    #[arg(long, default_value = "affine")]
    pub stage: String,
    #[arg(long, default_value_t = 10)]
    pub epochs: u64,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Peak learning rate (Adam), reached after the warm-up, then cosine to lr·min-lr-ratio.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f32,
    #[arg(long, default_value_t = 0.05)]
    pub min_lr_ratio: f32,
    #[arg(long, default_value_t = 200)]
    pub warmup: u64,
    /// Decoupled weight decay (AdamW); 0 = plain Adam.
    #[arg(long, default_value_t = 0.0)]
    pub weight_decay: f32,
    /// Keep an exponential moving average of the weights with this decay (e.g. 0.999).
    #[arg(long)]
    pub ema: Option<f32>,
    /// λ of E_UV, E_grad, E_verts (docs/conventions.md §5).
    #[arg(long, default_value_t = 1.0)]
    pub lambda_uv: f32,
    #[arg(long, default_value_t = 1.0)]
    pub lambda_grad: f32,
    #[arg(long, default_value_t = 1.0)]
    pub lambda_verts: f32,
    /// λ of E_joints, the L1 of the 21 keypoints regressed from the mesh (not in the paper; 0: off).
    #[arg(long, default_value_t = 0.0)]
    pub lambda_joints: f32,
    /// Turn the augmentation (scale, rotation, colour-channel permutation) off.
    #[arg(long)]
    pub no_augment: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory: checkpoint, weights, log.jsonl, loss.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its checkpoint (same options).
    #[arg(long)]
    pub resume: bool,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 250)]
    pub checkpoint_every: u64,
    /// Keep the weights (the EMA weights with --ema) every N steps in RUN/snapshots/, for
    /// averaging along the run (`i2uv convert A B ... --out MEAN`).
    #[arg(long, value_name = "N")]
    pub snapshot_every: Option<u64>,
    /// Stop after this many steps (resume later with --resume).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Stop at the first step end after this many minutes, with a checkpoint (resume later with
    /// --resume).
    #[arg(long)]
    pub time_limit: Option<f64>,
    /// Batches decoded (or rendered) ahead on a worker thread, the next one uploaded during the
    /// step; 0 loads each batch at the start of its step. The batches are the same.
    #[arg(long, default_value_t = DEFAULT_PREFETCH)]
    pub prefetch: usize,
}

pub fn train(args: &TrainArgs) -> anyhow::Result<()> {
    let stage = Stage::parse(&args.stage)?;
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let time_limit = match args.time_limit {
        None => None,
        Some(minutes) if minutes > 0.0 => Some(
            std::time::Duration::try_from_secs_f64(minutes * 60.0)
                .map_err(|_| anyhow::anyhow!("--time-limit {minutes} is too large"))?,
        ),
        Some(minutes) => bail!("--time-limit must be a positive number of minutes, got {minutes}"),
    };
    if !(args.lr > 0.0 && args.lr.is_finite()) {
        bail!("--lr must be a positive number, got {}", args.lr);
    }
    let checkpoint = args.out.join(CHECKPOINT_FILE);
    if args.resume && !checkpoint.exists() {
        bail!(
            "--resume: {} does not exist (start the run without --resume)",
            checkpoint.display()
        );
    }
    if !args.resume && checkpoint.exists() {
        bail!(
            "{} already holds a run: pass --resume to continue it, or choose another --out",
            args.out.display()
        );
    }
    if args.backbone_width.is_some() && args.weights.is_some() {
        bail!("--backbone-width describes a fresh network: it cannot be combined with --weights, whose file gives the width");
    }
    let weights = match &args.weights {
        Some(p) => Weights::load(p).with_context(|| p.display().to_string())?,
        None => Weights::init(
            &ModelConfig::named_with_width(&args.config, args.backbone_width)
                .context("--backbone-width")?,
            args.seed,
        )?,
    };
    let ctx = GpuContext::new()?;
    let opts = TrainOptions {
        stage,
        data: args.data.clone(),
        backgrounds: args.backgrounds.clone(),
        photo_rate: args.photo_rate,
        synergy_rate: args.synergy_rate,
        distractor_rate: args.distractor_rate,
        edge_rate: args.edge_rate,
        val: args.val.clone(),
        val_limit: args.val_limit,
        val_every: args.val_every,
        epochs: args.epochs,
        batch: args.batch,
        lr: args.lr,
        min_lr_ratio: args.min_lr_ratio,
        warmup: args.warmup,
        weight_decay: args.weight_decay,
        ema: args.ema,
        loss: LossWeights {
            uv: args.lambda_uv,
            grad: args.lambda_grad,
            verts: args.lambda_verts,
            joints: args.lambda_joints,
        },
        augment: (!args.no_augment).then(AugmentConfig::default),
        seed: args.seed,
        out: args.out.clone(),
        checkpoint_every: args.checkpoint_every.max(1),
        max_steps: args.max_steps,
        snapshot_every: args.snapshot_every,
        time_limit,
        prefetch: args.prefetch,
    };
    let mut trainer = Trainer::new(&ctx, &weights, HandModel::generic()?, opts)?;
    if args.resume {
        trainer.resume(&checkpoint)?;
    }
    let total = trainer.total_steps();
    eprintln!(
        "{}: {} stage, data {}, loss λ {}, {} steps per epoch, {} steps in all (from step {}); {:.2} GFLOP per sample, {:.0} MiB of activations and gradients",
        ctx.describe().lines().next().unwrap_or(""),
        stage.name(),
        trainer.data_name(),
        loss_weights_text(trainer.opts.loss),
        trainer.steps_per_epoch,
        total,
        trainer.step,
        2.0 * trainer.macs_per_sample as f64 / 1e9,
        trainer.activation_bytes as f64 / (1 << 20) as f64
    );
    let flops = 2.0 * trainer.macs_per_sample as f64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_position(trainer.step);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut rate = None::<f64>;
    trainer.run(|event| match event {
        Event::Step(s) => {
            let r = rate.map_or(s.samples_per_s as f64, |r| {
                0.9 * r + 0.1 * s.samples_per_s as f64
            });
            rate = Some(r);
            bar.set_position(s.step);
            bar.set_message(format!(
                "loss {:.4}  lr {:.2e}  {:.1} samples/s  {:.1} GFLOP/s",
                s.loss,
                s.lr,
                r,
                r * flops / 1e9
            ));
        }
        Event::Val(v) => bar.println(format!(
            "step {} (epoch {}): validation on {} samples: PA-MPJPE {:.2} mm, PA-MPVPE {:.2} mm",
            v.step, v.epoch, v.samples, v.pa_mpjpe_mm, v.pa_mpvpe_mm
        )),
        Event::Checkpoint(step) => bar.println(format!(
            "step {step}: checkpoint written to {}",
            args.out.display()
        )),
    })?;
    bar.finish();
    Ok(())
}

#[derive(Args, Debug)]
pub struct GradcheckArgs {
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Only ops whose name contains this.
    #[arg(long)]
    pub filter: Option<String>,
    /// Instead: write the ground truth for python/make_grad_fixture.py (the PyTorch autograd
    /// comparison on the tiny18 parity fixture) to this file, and stop.
    #[arg(long)]
    pub write_torch_targets: Option<PathBuf>,
}

/// Every op's gradient checks (CPU vs finite differences, GPU vs CPU), as a table.
pub fn gradcheck_rows(ctx: &GpuContext, seed: u64) -> crate::Result<Vec<GradCheckRow>> {
    let mut rng = Rng::new(seed);
    let mut rows = Vec::new();
    rows.extend(crate::ops::conv2d_grad::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::ops::batch_norm_train::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::ops::activation_grad::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::ops::pool_grad::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::ops::upsample_grad::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::ops::grid_sample_grad::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::train::loss::gradcheck(ctx, &mut rng)?);
    rows.extend(crate::train::netcheck::gradcheck(ctx, &mut rng)?);
    Ok(rows)
}

pub fn gradcheck(args: &GradcheckArgs) -> anyhow::Result<()> {
    let ctx = GpuContext::new()?;
    if let Some(path) = &args.write_torch_targets {
        let targets = crate::train::netcheck::torch_targets(&ctx, 64, args.seed)?;
        let tensors = targets
            .into_iter()
            .map(|(k, t)| {
                let s = t.shape;
                (
                    k,
                    crate::model::weights::Param {
                        shape: vec![s.n, s.c, s.h, s.w],
                        data: t.data,
                    },
                )
            })
            .collect();
        crate::model::weights::write_tensor_file(path, &tensors, Default::default())?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    let mut rows = gradcheck_rows(&ctx, args.seed)?;
    if let Some(f) = &args.filter {
        rows.retain(|r| r.op.contains(f.as_str()));
    }
    print!("{}", format_table(&rows));
    let failed = rows.iter().filter(|r| !r.passed()).count();
    if failed > 0 {
        bail!("{failed} of {} gradient checks failed", rows.len());
    }
    println!("all {} gradient checks passed", rows.len());
    Ok(())
}

/// The λ of the loss terms as the run prints them: `uv 1, grad 1, verts 1, joints 0`.
fn loss_weights_text(w: LossWeights) -> String {
    TERM_NAMES
        .iter()
        .zip(w.as_array())
        .map(|(n, w)| format!("{n} {w}"))
        .collect::<Vec<_>>()
        .join(", ")
}
