//! `i2uv bench train`: the training step's throughput, and where its time goes.
//!
//! A few warm-up steps, then `iters` timed steps (loader, augmentation, forward, losses,
//! backward, Adam: exactly what `i2uv train` runs) whose median gives samples/s and the
//! effective GFLOP/s. Then one more step runs dispatch by dispatch, each timed on its own, and the
//! times are summed by (stage, kernel): in the `backward` stage, `conv2d.wgsl` is the input
//! gradient (the forward kernel on flipped weights) and `conv2d_grad.wgsl::dw` the weight
//! gradient. The weights move as in training (these are real steps) but nothing is written.
//!
//! The loader's part: per timed step, how long the step waited for its batch to be decoded
//! (or rendered, `--data synth:SEED`), how long the host took to write it into the GPU's
//! buffers, and how long the worker thread took to make it (overlapping the step); in the
//! profile, its preparation kernels as stage `loader`. `--prefetch 0` loads each batch at
//! the start of its step, with nothing overlapping, for comparison.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::bench::model::median;
use crate::data::{DataSpec, DEFAULT_PREFETCH};
use crate::gpu::GpuContext;
use crate::hand::HandModel;
use crate::model::{ModelConfig, Weights};
use crate::synth::DEFAULT_PHOTO_RATE;
use crate::train::augment::AugmentConfig;
use crate::train::loss::LossWeights;
use crate::train::net::Stage;
use crate::train::trainer::{TrainOptions, Trainer};

/// Options of `i2uv bench train`.
#[derive(Args, Clone, Debug)]
pub struct TrainBenchArgs {
    /// `small` or `paper` (ignored with --weights).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Base width of the ResNet (the configuration's is 64; ignored with --weights).
    #[arg(long)]
    pub backbone_width: Option<usize>,
    /// Start from these weights instead of a random initialisation.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// A training dataset (an `i2uv synth` directory), or `synth:SEED[:COUNT]` (rendered in the
    /// process).
    #[arg(long)]
    pub data: DataSpec,
    /// `affine` or `sr`.
    #[arg(long, default_value = "affine")]
    pub stage: String,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Also list this many of the slowest single dispatches, with their layer.
    #[arg(long, default_value_t = 0)]
    pub top: usize,
    /// Batches decoded ahead on the loader's worker thread (0: load each batch at the start of
    /// its step).
    #[arg(long, default_value_t = DEFAULT_PREFETCH)]
    pub prefetch: usize,
    /// Time the step with an EMA of this decay (as `train --ema`: the weights' and batch norm's
    /// running statistics' averages).
    #[arg(long)]
    pub ema: Option<f32>,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &TrainBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.iters >= 1, "--iters must be at least 1");
    anyhow::ensure!(args.batch >= 1, "--batch must be at least 1");
    let stage = Stage::parse(&args.stage)?;
    let weights = match &args.weights {
        Some(path) => Weights::load(path)?,
        None => Weights::init(
            &ModelConfig::named_with_width(&args.config, args.backbone_width)?,
            0,
        )?,
    };
    let ctx = GpuContext::new()?;
    let opts = TrainOptions {
        stage,
        data: args.data.clone(),
        backgrounds: None,
        photo_rate: DEFAULT_PHOTO_RATE,
        synergy_rate: None,
        distractor_rate: None,
        edge_rate: None,
        val: None,
        val_limit: 0,
        epochs: 1,
        batch: args.batch,
        lr: 1e-4,
        min_lr_ratio: 0.05,
        warmup: 0,
        weight_decay: 0.0,
        ema: args.ema,
        loss: LossWeights::default(),
        augment: Some(AugmentConfig::default()),
        seed: 0,
        // Never written: the bench saves no checkpoint.
        out: std::env::temp_dir().join("i2uv-bench-train"),
        checkpoint_every: u64::MAX,
        max_steps: None,
        val_every: None,
        snapshot_every: None,
        time_limit: None,
        prefetch: args.prefetch,
    };
    let mut trainer = Trainer::new(&ctx, &weights, HandModel::generic()?, opts)?;
    let steps = args.warmup + args.iters + 1;
    anyhow::ensure!(
        trainer.steps_per_epoch >= steps as u64,
        "{}: {} batches of {} per epoch, the bench needs {steps}",
        args.data,
        trainer.steps_per_epoch,
        args.batch
    );
    for _ in 0..args.warmup {
        trainer.train_step()?;
    }
    let mut wall = Vec::new();
    let (mut wait, mut upload, mut work) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..args.iters {
        let t = Instant::now();
        trainer.train_step()?;
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        let l = trainer.load_timing();
        wait.push(l.wait_ms);
        upload.push(l.upload_ms);
        work.push(l.work_ms);
    }
    let ms = median(&mut wall);
    let (wait_ms, upload_ms, work_ms) = (median(&mut wait), median(&mut upload), median(&mut work));
    // Everything the trainer holds (weights, gradients, optimiser state, activations and
    // scratch of the recorded step), at its most during the steps above.
    let peak_mib = ctx.peak_memory() as f64 / (1u64 << 20) as f64;
    let flop_per_sample = 2.0 * trainer.macs_per_sample as f64;
    let samples_per_s = args.batch as f64 / (ms * 1e-3);
    let gflops = samples_per_s * flop_per_sample / 1e9;

    let profile = trainer.profile_step()?;
    let dispatches = profile.dispatches;
    let load_ms = profile.load.wait_ms + profile.load.upload_ms;
    let loader_gpu_ms: f64 = dispatches
        .iter()
        .filter(|d| d.stage == "loader")
        .map(|d| d.ms)
        .sum();
    // On the step's path: the wait, the host's upload and the preparation kernels (profiled
    // one submission each, so an upper bound).
    let loader_share = (wait_ms + upload_ms + loader_gpu_ms) / ms;
    let making = match args.data {
        DataSpec::Synth { .. } => "rendering",
        DataSpec::Dir(_) => "decoding",
    };
    let mut groups: BTreeMap<(String, String), (usize, f64)> = BTreeMap::new();
    for d in &dispatches {
        let key = (d.stage.clone(), format!("{}::{}", d.file, d.entry));
        let g = groups.entry(key).or_default();
        g.0 += 1;
        g.1 += d.ms;
    }
    let mut rows: Vec<_> = groups.into_iter().collect();
    rows.sort_by(|a, b| b.1 .1.total_cmp(&a.1 .1));
    let profiled: f64 = load_ms + rows.iter().map(|r| r.1 .1).sum::<f64>();
    let config = args
        .weights
        .as_ref()
        .map_or(args.config.clone(), |p| p.display().to_string());
    if args.json {
        let parts: Vec<serde_json::Value> = rows
            .iter()
            .map(|((stage, kernel), (count, t))| {
                serde_json::json!({"stage": stage, "kernel": kernel, "dispatches": count, "ms": t})
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "adapter": ctx.info.name, "driver": ctx.info.driver_info,
                "backend": format!("{:?}", ctx.info.backend),
                "config": config, "stage": stage.name(), "batch": args.batch,
                "input_size": weights.config.input_size,
                "ms_per_step": ms, "samples_per_s": samples_per_s,
                "gflop_per_sample": flop_per_sample / 1e9, "gflops": gflops,
                "peak_tensor_mib": peak_mib,
                "data": args.data.to_string(), "prefetch": args.prefetch,
                "loader": {"wait_ms": wait_ms, "upload_ms": upload_ms, "work_ms": work_ms,
                           "gpu_ms": loader_gpu_ms, "share": loader_share},
                "profile": {"load_ms": load_ms, "dispatches": dispatches.len(),
                            "total_ms": profiled, "parts": parts},
            })
        );
        return Ok(());
    }
    println!("{}", ctx.describe().lines().next().unwrap_or(""));
    println!(
        "{config}, {} stage, S = {}, batch {}: {ms:.0} ms per step (median of {}), {samples_per_s:.2} samples/s, {:.2} GFLOP per sample, {gflops:.1} GFLOP/s",
        stage.name(),
        weights.config.input_size,
        args.batch,
        args.iters,
        flop_per_sample / 1e9,
    );
    println!("peak GPU memory of tensors: {peak_mib:.0} MiB");
    println!(
        "loader ({}, prefetch {}), median of the timed steps: waited {wait_ms:.1} ms for the batch, wrote it to the GPU in {upload_ms:.1} ms, {making} it took {work_ms:.1} ms ({}); with its {loader_gpu_ms:.1} ms of kernels, {:.2}% of the step",
        args.data,
        args.prefetch,
        if args.prefetch > 0 {
            "on the worker thread, during the step"
        } else {
            "in the step"
        },
        100.0 * loader_share
    );
    println!(
        "\none step, dispatch by dispatch ({} dispatches, {profiled:.0} ms with one submission each):",
        dispatches.len()
    );
    println!(
        "{:<10} {:<44} {:>6} {:>9} {:>6}",
        "stage", "kernel", "count", "ms", "share"
    );
    for (what, t) in [
        ("wait for the batch", profile.load.wait_ms),
        ("write the batch to the GPU (host)", profile.load.upload_ms),
    ] {
        println!(
            "{:<10} {:<44} {:>6} {:>9.1} {:>5.1}%",
            "loader",
            what,
            1,
            t,
            100.0 * t / profiled
        );
    }
    for ((stage, kernel), (count, t)) in &rows {
        println!(
            "{:<10} {:<44} {:>6} {:>9.1} {:>5.1}%",
            stage,
            kernel,
            count,
            t,
            100.0 * t / profiled
        );
    }
    if args.top > 0 {
        let mut slowest: Vec<_> = dispatches.iter().collect();
        slowest.sort_by(|a, b| b.ms.total_cmp(&a.ms));
        println!(
            "
the {} slowest dispatches:",
            args.top
        );
        println!(
            "{:<10} {:<26} {:<40} {:>16} {:>8}",
            "stage", "layer", "kernel", "workgroups", "ms"
        );
        for d in slowest.iter().take(args.top) {
            println!(
                "{:<10} {:<26} {:<40} {:>16} {:>8.1}",
                d.stage,
                d.label,
                format!("{}::{}", d.file, d.entry),
                format!("{:?}", d.workgroups),
                d.ms
            );
        }
    }
    Ok(())
}
