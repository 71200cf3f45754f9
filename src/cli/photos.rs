//! `i2uv eval-photos`: our 2D joints on real photos against MediaPipe's landmarks, beside the
//! constant predictor's (`eval::photos`, docs/validation.md).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::infer::{load_weights, template, Progress};
use crate::eval::photos::{self, LandmarkFile, TrainingFraming};
use crate::gpu::GpuContext;
use crate::infer::HandReconstructor;
use crate::synth::assets::Assets;

#[derive(Args, Debug)]
pub struct EvalPhotosArgs {
    /// Weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// Landmark file written by python/mediapipe_landmarks.py.
    #[arg(long)]
    pub landmarks: PathBuf,
    /// Folder of the photos the file names; default: the landmark file's folder.
    #[arg(long)]
    pub photos: Option<PathBuf>,
    /// Print the report as JSON (per hand: crop, both predictors' joints and scores).
    #[arg(long)]
    pub json: bool,
    /// Synthetic scenes the training framing and the constant predictor are measured on.
    #[arg(long, default_value_t = photos::FRAMING_SAMPLES)]
    pub framing_samples: usize,
    /// Template directory; default: the shipped generic hand.
    #[arg(long)]
    pub template: Option<PathBuf>,
}

pub fn eval_photos(args: &EvalPhotosArgs) -> anyhow::Result<()> {
    let file = LandmarkFile::read(&args.landmarks)?;
    let dir = match &args.photos {
        Some(d) => d.clone(),
        None => args
            .landmarks
            .parent()
            .map(|p| p.to_path_buf())
            .unwrap_or_default(),
    };
    if !dir.as_os_str().is_empty() && !dir.is_dir() {
        anyhow::bail!("photos {}: no such folder", dir.display());
    }
    // Before the slow set-up: every photo the file names is there.
    for photo in &file.images {
        let path = dir.join(&photo.image);
        if !path.is_file() {
            anyhow::bail!(
                "{}: photo {} (named by {}) does not exist",
                path.display(),
                photo.image,
                args.landmarks.display()
            );
        }
    }
    if args.framing_samples == 0 {
        anyhow::bail!("--framing-samples must be at least 1");
    }
    let weights = load_weights(&args.weights)?;
    let model = template(&args.template)?;
    let framing = TrainingFraming::measure(
        &Assets::new(model.clone())?,
        0,
        weights.config.input_size,
        args.framing_samples,
    )
    .context("measuring the training framing")?;
    eprintln!(
        "{}: {} hands in {} photos; training framing from {} scenes: joints' box {:.3} of the crop",
        args.landmarks.display(),
        file.hand_count(),
        file.images.len(),
        framing.samples,
        framing.joint_ratio
    );
    let ctx = GpuContext::new()?;
    let mut rec = HandReconstructor::builder(&ctx, &weights)
        .model(model)
        .keep_maps(false)
        .build()?;
    let mut bar = Progress::new(file.images.len(), "photos");
    let report = photos::evaluate(&mut rec, &file, &dir, &framing, |n| bar.step(n))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
