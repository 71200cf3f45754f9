//! `i2uv infer` (photo → meshes, joints, overlay) and `i2uv eval` (FreiHAND metrics on a dataset).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;

use crate::eval::driver;
use crate::eval::photos::{LandmarkFile, TrainingFraming};
use crate::gpu::GpuContext;
use crate::hand::{CropBox, HandModel, Intrinsics, Side};
use crate::infer::export::{self, GlbMesh, HandJson};
use crate::infer::preprocess::{self, HandBox};
use crate::infer::{Camera, Frame, HandReconstructor};
use crate::io::write_atomic;
use crate::model::Weights;
use crate::synth::assets::Assets;

#[derive(Args, Debug)]
pub struct InferArgs {
    /// Images (PNG, JPEG) or folders of them. With --landmarks: at most one folder, where the
    /// photos the file names are read from (default: the file's own folder).
    #[arg(required_unless_present = "landmarks")]
    pub inputs: Vec<PathBuf>,
    /// Weights file (`i2uv init` makes untrained ones).
    #[arg(long)]
    pub weights: PathBuf,
    /// Hand box in pixels `x,y,w,h` (the crop is centred on it, the box's larger side 3/4 of it);
    /// default: the whole image.
    #[arg(long)]
    pub bbox: Option<HandBox>,
    /// `right` or `left` (left hands are mirrored in and out).
    #[arg(long, default_value = "right")]
    pub side: Side,
    /// Output folder.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Focal length in pixels (principal point at the image centre): outputs in metres.
    #[arg(long)]
    pub focal: Option<f64>,
    /// Intrinsics `fx,fy,cx,cy` or the 9 numbers of K (row-major): outputs in metres.
    #[arg(long = "K")]
    pub k: Option<String>,
    /// Images per GPU batch.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Template directory (generic-hand.obj + rig); default: the shipped generic hand.
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// A landmark file (python/mediapipe_landmarks.py): every hand it holds, with its side, each
    /// cropped from its landmarks' box as the training crops frame a hand (as eval-photos does).
    /// Outputs are NAME.* for a photo with one hand, NAME.hand0.*, NAME.hand1.* for several.
    #[arg(long, conflicts_with_all = ["bbox", "side"])]
    pub landmarks: Option<PathBuf>,
}

/// What `eval` and `eval-sr` share.
#[derive(Args, Debug)]
pub struct EvalRun {
    /// Weights file.
    #[arg(long)]
    pub weights: PathBuf,
    /// A dataset root: i2uv's (meta.json) or FreiHAND's ({evaluation,training}_{K,xyz,verts}.json
    /// beside {evaluation,training}/rgb/; the evaluation set when both are complete). Also a
    /// FreiHAND set folder (training/, evaluation/) or its rgb/ folder.
    #[arg(long)]
    pub data: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Images per GPU batch.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Evaluate only the first N samples.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Template directory; default: the shipped generic hand.
    #[arg(long)]
    pub template: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub run: EvalRun,
    /// Write predictions in FreiHAND's format `[xyz, verts]`.
    #[arg(long)]
    pub dump_pred: Option<PathBuf>,
    /// Write the joints with SRNet's fine mesh in the same format (`[xyz, fine verts]`), for
    /// `synth preview --pred`.
    #[arg(long)]
    pub dump_pred_fine: Option<PathBuf>,
}

/// `--data` must have depth maps (an i2uv dataset's depth/%08d.png).
#[derive(Args, Debug)]
pub struct EvalSrArgs {
    #[command(flatten)]
    pub run: EvalRun,
}

pub(crate) fn template(dir: &Option<PathBuf>) -> anyhow::Result<HandModel> {
    Ok(match dir {
        Some(d) => HandModel::load_dir(d).with_context(|| format!("template {}", d.display()))?,
        None => HandModel::generic()?,
    })
}

pub(crate) fn load_weights(path: &Path) -> anyhow::Result<Weights> {
    if !path.exists() {
        bail!("weights {}: no such file", path.display());
    }
    let w = Weights::load(path).with_context(|| format!("weights {}", path.display()))?;
    if w.config.template == "none" {
        eprintln!(
            "note: {} is not tied to a template (untrained weights?): the output is not a real hand",
            path.display()
        );
    }
    Ok(w)
}

/// A one-line progress bar on stderr.
pub struct Progress {
    total: usize,
    done: usize,
    what: &'static str,
    start: std::time::Instant,
}

impl Progress {
    pub fn new(total: usize, what: &'static str) -> Self {
        Self {
            total,
            done: 0,
            what,
            start: std::time::Instant::now(),
        }
    }

    /// Prints a line of its own, below the bar when one is showing.
    pub fn note(&mut self, line: &str) {
        if self.total >= 2 && self.done > 0 && self.done < self.total {
            eprintln!();
        }
        eprintln!("{line}");
    }

    pub fn step(&mut self, n: usize) {
        self.done += n;
        if self.total < 2 {
            return;
        }
        let w = 30;
        let filled = w * self.done / self.total.max(1);
        let rate = self.done as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        eprint!(
            "\r[{}{}] {}/{} {} ({rate:.1}/s)",
            "#".repeat(filled),
            " ".repeat(w - filled),
            self.done,
            self.total,
            self.what
        );
        if self.done >= self.total {
            eprintln!();
        }
        let _ = std::io::stderr().flush();
    }
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
}

/// Files and folders → the image files, folders listed in name order.
pub fn collect_inputs(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|q| q.is_file() && is_image(q))
                .collect();
            v.sort();
            if v.is_empty() {
                bail!("{}: no PNG or JPEG images in this folder", p.display());
            }
            out.extend(v);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

fn parse_k(s: &str) -> anyhow::Result<Intrinsics> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--K '{s}': numbers separated by commas"))?;
    match v.len() {
        4 => Ok(Intrinsics {
            fx: v[0],
            fy: v[1],
            cx: v[2],
            cy: v[3],
        }),
        9 => Ok(Intrinsics {
            fx: v[0],
            fy: v[4],
            cx: v[2],
            cy: v[5],
        }),
        n => bail!("--K '{s}': 4 (fx,fy,cx,cy) or 9 numbers, {n} given"),
    }
}

/// One hand to reconstruct: a photo, where its crop comes from, and the name of its outputs.
struct Job {
    path: PathBuf,
    /// Output files are `stem.*`.
    stem: String,
    /// How failures name it: the path, and the hand where the photo has several.
    label: String,
    side: Side,
    /// The box the crop was made from, as written to the JSON.
    bbox: Option<HandBox>,
    /// A crop fixed in advance (from a landmark box), else `preprocess::crop_for` of `bbox`.
    crop: Option<CropBox>,
    /// The photo's size the landmarks were found on.
    size: Option<(u32, u32)>,
}

fn file_stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "hand".into())
}

/// The jobs of plain `infer`: every image, one hand each, from `--bbox` and `--side`.
fn image_jobs(args: &InferArgs) -> anyhow::Result<Vec<Job>> {
    Ok(collect_inputs(&args.inputs)?
        .into_iter()
        .map(|path| Job {
            stem: file_stem(&path),
            label: path.display().to_string(),
            path,
            side: args.side,
            bbox: args.bbox,
            crop: None,
            size: None,
        })
        .collect())
}

/// The jobs of `infer --landmarks FILE`: every hand of every photo the file names.
fn landmark_jobs(
    args: &InferArgs,
    file: &Path,
    model: &HandModel,
    size: usize,
) -> anyhow::Result<Vec<Job>> {
    let marks = LandmarkFile::read(file)?;
    let dir = match args.inputs.as_slice() {
        [] => file.parent().map(Path::to_path_buf).unwrap_or_default(),
        [d] if d.is_dir() => d.clone(),
        _ => bail!("with --landmarks, give at most one input: the folder of the photos"),
    };
    let framing = TrainingFraming::generic(&Assets::new(model.clone())?, size)
        .context("measuring the training framing")?;
    let mut jobs = Vec::new();
    for photo in &marks.images {
        let path = dir.join(&photo.image);
        for (k, h) in photo.hands.iter().enumerate() {
            let (stem, label) = match photo.hands.len() {
                1 => (file_stem(&path), path.display().to_string()),
                _ => (
                    format!("{}.hand{k}", file_stem(&path)),
                    format!("{} (hand {k})", path.display()),
                ),
            };
            let bbox = h.hand_box();
            jobs.push(Job {
                crop: Some(
                    framing
                        .crop(&bbox, h.side)
                        .with_context(|| format!("{}, hand {k}", photo.image))?,
                ),
                bbox: Some(bbox),
                side: h.side,
                size: Some((photo.width, photo.height)),
                stem,
                label,
                path: path.clone(),
            });
        }
    }
    if jobs.is_empty() {
        bail!("{}: no hand in the landmark file", file.display());
    }
    Ok(jobs)
}

/// The photo of `job` and its crop.
fn frame_job(job: &Job) -> anyhow::Result<(image::RgbaImage, CropBox)> {
    let img = preprocess::load_image(&job.path)?;
    if let Some((w, h)) = job.size {
        if (img.width(), img.height()) != (w, h) {
            bail!(
                "{}×{} pixels, but the landmarks were found on {w}×{h}",
                img.width(),
                img.height()
            );
        }
    }
    let crop = match job.crop {
        Some(c) => c,
        None => preprocess::crop_for(img.width(), img.height(), job.bbox)?,
    };
    Ok((img, crop))
}

/// One hand's outputs: meshes (OBJ, GLB), joints (JSON) and the overlay (`fine_edges`: the
/// fine topology's edges, for its wireframe).
fn write_outputs(
    out: &Path,
    rec: &HandReconstructor,
    fine_edges: &[[u32; 2]],
    job: &Job,
    img: &image::RgbaImage,
    hand: &crate::infer::Hand,
    trained: bool,
) -> anyhow::Result<()> {
    let base = |ext: &str| out.join(format!("{}.{ext}", job.stem));
    let note = vec![
        format!("i2uv infer {}", job.path.display()),
        export::units(hand).to_string(),
    ];
    let coarse = rec.model().mesh(hand.vertices.clone(), hand.side)?;
    coarse.write_obj(&base("coarse.obj"), &note)?;
    let fine = rec.fine().mesh_for(hand.vertices_fine.clone(), hand.side)?;
    fine.write_obj(&base("fine.obj"), &note)?;
    export::write_glb(
        &base("glb"),
        &[
            GlbMesh {
                name: "fine",
                positions: &fine.positions,
                faces: &fine.faces,
            },
            GlbMesh {
                name: "coarse",
                positions: &coarse.positions,
                faces: &coarse.faces,
            },
        ],
    )?;
    let json = HandJson {
        image: job.path.display().to_string(),
        side: hand.side,
        bbox: job.bbox,
        crop: hand.crop,
        units: export::units(hand),
        root_depth: hand.root_depth,
        joints3d: &hand.joints3d,
        joints2d: &hand.joints2d,
        weights_trained: trained,
    };
    write_atomic(
        &base("json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    let ov = export::overlay(img, hand, fine_edges);
    crate::hand::render::write_png(&base("overlay.png"), &ov)?;
    Ok(())
}

/// Why `path` failed, without repeating the path where the message starts with it.
fn reason(path: &Path, e: &anyhow::Error) -> String {
    let text = format!("{e:#}");
    let prefix = format!("{}: ", path.display());
    text.strip_prefix(&prefix).unwrap_or(&text).to_string()
}

/// Reconstructs every hand. One whose photo cannot be read, framed, reconstructed or written is
/// reported (path and reason) and the others go on; the run then fails with a summary.
pub fn infer(args: &InferArgs) -> anyhow::Result<()> {
    let weights = load_weights(&args.weights)?;
    let model = template(&args.template)?;
    let jobs = match &args.landmarks {
        Some(file) => landmark_jobs(args, file, &model, weights.config.input_size)?,
        None => image_jobs(args)?,
    };
    let trained = weights.config.template != "none";
    let ctx = GpuContext::new()?;
    let mut rec = HandReconstructor::builder(&ctx, &weights)
        .model(model)
        .build()?;
    // The overlays' wireframe: the fine topology's edges, once.
    let fine_edges = crate::synth::preview::edges(&rec.fine().mesh.faces);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let k_fixed = args.k.as_deref().map(parse_k).transpose()?;
    let what = if args.landmarks.is_some() {
        "hands"
    } else {
        "images"
    };
    let mut bar = Progress::new(jobs.len(), what);
    let mut failed: Vec<String> = Vec::new();
    let mut fail = |bar: &mut Progress, job: &Job, e: anyhow::Error| {
        bar.note(&format!("{}: {}", job.label, reason(&job.path, &e)));
        failed.push(job.label.clone());
    };
    for chunk in jobs.chunks(args.batch.max(1)) {
        let mut loaded = Vec::with_capacity(chunk.len());
        for job in chunk {
            match frame_job(job) {
                Ok((img, crop)) => loaded.push((job, img, crop)),
                Err(e) => fail(&mut bar, job, e),
            }
        }
        let frames: Vec<Frame> = loaded
            .iter()
            .map(|(job, img, crop)| {
                let intrinsics = k_fixed.or(args.focal.map(|f| Intrinsics {
                    fx: f,
                    fy: f,
                    cx: 0.5 * (img.width() as f64 - 1.0),
                    cy: 0.5 * (img.height() as f64 - 1.0),
                }));
                Frame {
                    image: img,
                    crop: *crop,
                    side: job.side,
                    camera: intrinsics.map(|intrinsics| Camera {
                        intrinsics,
                        root_depth: None,
                    }),
                }
            })
            .collect();
        match rec.reconstruct(&frames) {
            Ok(hands) => {
                for ((job, img, _), hand) in loaded.iter().zip(&hands) {
                    if let Err(e) =
                        write_outputs(&args.out, &rec, &fine_edges, job, img, hand, trained)
                    {
                        fail(&mut bar, job, e);
                    }
                }
            }
            Err(e) => {
                let e = anyhow::Error::from(e).context("reconstruction");
                for (job, _, _) in &loaded {
                    fail(&mut bar, job, anyhow::anyhow!("{e:#}"));
                }
            }
        }
        bar.step(chunk.len());
    }
    let written = jobs.len() - failed.len();
    if written > 0 {
        println!(
            "wrote {written} hand(s) to {} (.coarse.obj, .fine.obj, .glb, .json, .overlay.png)",
            args.out.display()
        );
    }
    if !failed.is_empty() {
        bail!(
            "{} of {} {what} failed: {}",
            failed.len(),
            jobs.len(),
            failed.join(", ")
        );
    }
    Ok(())
}

/// The samples of `--data DIR` (see [`driver::locate`]), cut to `--limit`; says on stderr what
/// was found.
fn eval_samples(run: &EvalRun) -> anyhow::Result<Vec<driver::GtSample>> {
    let loc = driver::locate(&run.data)?;
    let mut samples = driver::read_location(&loc)?;
    let total = samples.len();
    if let Some(n) = run.limit {
        samples.truncate(n);
    }
    if samples.is_empty() {
        bail!("{}: no samples", run.data.display());
    }
    let what = match &loc {
        driver::DatasetLocation::I2uv(dir) => format!("i2uv dataset {}", dir.display()),
        driver::DatasetLocation::Freihand { set, .. } => format!(
            "FreiHAND-layout set '{}' in {}",
            set.set,
            set.root.display()
        ),
    };
    eprintln!("{what}: {} of {total} samples", samples.len());
    Ok(samples)
}

/// Runs `f` with a reconstructor for `--weights` and `--template` on a fresh GPU context.
fn with_reconstructor<T>(
    run: &EvalRun,
    f: impl FnOnce(&mut HandReconstructor) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let weights = load_weights(&run.weights)?;
    let model = template(&run.template)?;
    let ctx = GpuContext::new()?;
    let mut rec = HandReconstructor::builder(&ctx, &weights)
        .model(model)
        .build()?;
    f(&mut rec)
}

pub fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    let run = &args.run;
    let samples = eval_samples(run)?;
    let (report, pred) = with_reconstructor(run, |rec| {
        let mut bar = Progress::new(samples.len(), "samples");
        Ok(driver::evaluate(rec, &samples, run.batch, |n| bar.step(n))?)
    })?;
    if let Some(p) = &args.dump_pred {
        write_atomic(p, serde_json::to_string(&pred.freihand)?.as_bytes())?;
    }
    if let Some(p) = &args.dump_pred_fine {
        write_atomic(p, serde_json::to_string(&pred.with_fine_mesh())?.as_bytes())?;
    }
    if run.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}

pub fn eval_sr(args: &EvalSrArgs) -> anyhow::Result<()> {
    let run = &args.run;
    let samples = eval_samples(run)?;
    if samples.iter().all(|s| s.depth.is_none()) {
        bail!(
            "{}: no sample has a depth map (depth/%08d.png of an i2uv dataset)",
            run.data.display()
        );
    }
    let r = with_reconstructor(run, |rec| {
        let mut bar = Progress::new(samples.len(), "samples");
        Ok(driver::evaluate_sr(rec, &samples, run.batch, |n| {
            bar.step(n)
        })?)
    })?;
    if run.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("depth pixels: {}", r.pixels);
        if r.pixels == 0 {
            println!(
                "(no pixel where the observed depth and all three renderings overlap: \
                 untrained weights?)"
            );
        }
        for (name, d) in [
            ("coarse mesh", r.coarse),
            ("fine mesh (SRNet)", r.fine),
            ("fine → coarse topology", r.fine_to_coarse),
        ] {
            println!(
                "{name:<24} RMSE {:>8.2} mm   PSNR {:>6.2} dB",
                d.rmse_mm, d.psnr
            );
        }
    }
    Ok(())
}
