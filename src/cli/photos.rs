//! `i2uv eval-photos`: our 2D joints on real photos against MediaPipe's landmarks, beside the
//! constant predictor's (`eval::photos`, docs/validation.md); `--sheet` draws our fine mesh too.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use crate::cli::infer::{load_weights, template, Progress};
use crate::eval::photos::{self, LandmarkFile, TrainingFraming};
use crate::gpu::GpuContext;
use crate::hand::render::write_png;
use crate::hand::CropBox;
use crate::infer::preprocess;
use crate::infer::HandReconstructor;
use crate::synth::assets::Assets;
use crate::synth::preview::{contact_sheet, edges, skeleton, wireframe};
use image::{Rgb, RgbImage};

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
    /// Also write a contact sheet (PNG): each hand's crop with MediaPipe's joints in white and
    /// ours in colour.
    #[arg(long)]
    pub sheet: Option<PathBuf>,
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
    if let Some(path) = &args.sheet {
        let fine_edges = edges(&rec.fine().mesh.faces);
        write_sheet(&report, &file, &dir, &fine_edges, path)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    if let Some(path) = &args.sheet {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// Side of a sheet's tiles in pixels.
const TILE: u32 = 256;

/// The crop of `photo` resampled (bilinear, black outside the photo) to a `TILE`-pixel square.
fn crop_tile(photo: &image::RgbaImage, crop: &CropBox) -> RgbImage {
    let step = crop.size / TILE as f64;
    let at = |x: i64, y: i64| -> [f64; 3] {
        if x < 0 || y < 0 || x >= photo.width() as i64 || y >= photo.height() as i64 {
            return [0.0; 3];
        }
        let p = photo.get_pixel(x as u32, y as u32).0;
        [p[0] as f64, p[1] as f64, p[2] as f64]
    };
    RgbImage::from_fn(TILE, TILE, |tx, ty| {
        // The tile's pixel centre in photo pixels (centres at integers).
        let u = crop.x0 + (tx as f64 + 0.5) * step - 0.5;
        let v = crop.y0 + (ty as f64 + 0.5) * step - 0.5;
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let mut c = [0.0; 3];
        for (dx, dy, w) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let p = at(x0 + dx, y0 + dy);
            for k in 0..3 {
                c[k] += w * p[k];
            }
        }
        Rgb(c.map(|v| v.round().clamp(0.0, 255.0) as u8))
    })
}

/// Each hand of `report`: its crop, our fine mesh (`fine_edges`: the fine topology's edges), the
/// reference's joints in white and ours in colour.
fn write_sheet(
    report: &photos::PhotoReport,
    file: &LandmarkFile,
    dir: &Path,
    fine_edges: &[[u32; 2]],
    out: &Path,
) -> anyhow::Result<()> {
    let mut tiles = Vec::with_capacity(report.hands.len());
    for h in &report.hands {
        let photo = preprocess::load_image(&dir.join(&h.image))?;
        let reference = file
            .images
            .iter()
            .find(|p| p.image == h.image)
            .and_then(|p| p.hands.get(h.hand))
            .with_context(|| format!("{} hand {}: not in the landmark file", h.image, h.hand))?;
        let to_tile = |q: &[f64; 2]| {
            let k = TILE as f64 / h.crop.size;
            [(q[0] - h.crop.x0) * k, (q[1] - h.crop.y0) * k]
        };
        let mut tile = crop_tile(&photo, &h.crop);
        let theirs: Vec<[f64; 2]> = reference.landmarks.iter().map(to_tile).collect();
        let ours: Vec<[f64; 2]> = h.joints2d.iter().map(to_tile).collect();
        let mesh: Vec<[f64; 2]> = h.fine2d.iter().map(to_tile).collect();
        wireframe(&mut tile, &mesh, fine_edges, 0.3);
        skeleton(&mut tile, &theirs, Some([255, 255, 255]), 1.0);
        skeleton(&mut tile, &ours, None, 1.0);
        tiles.push(tile);
    }
    write_png(out, &contact_sheet(&tiles, 3, 4))?;
    Ok(())
}
