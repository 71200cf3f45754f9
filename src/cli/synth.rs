//! `i2uv synth`: generate a synthetic dataset (i2uv or FreiHAND layout) with a progress bar and
//! the throughput at the end; `i2uv synth preview DIR`: a contact sheet of a dataset.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use crate::eval::driver::FreihandPred;
use crate::gpu::GpuContext;
use crate::hand::render::write_png;
use crate::hand::DEFAULT_SYNERGY_RATE;
use crate::hand::{HandModel, TemplateMesh};
use crate::synth::preview::{annotate, contact_sheet, edges, Overlay};
use crate::synth::sample::DEFAULT_BATCH;
use crate::synth::writer::DEFAULT_SHARD;
use crate::synth::{
    write_dataset, Assets, DatasetFormat, Generator, PhotoLibrary, SideChoice, SynthConfig,
    WriteOptions, DEFAULT_DISTRACTOR_RATE, DEFAULT_EDGE_RATE, DEFAULT_PHOTO_RATE,
};

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SynthArgs {
    #[command(subcommand)]
    pub action: Option<SynthAction>,
    #[command(flatten)]
    pub generate: GenerateArgs,
}

#[derive(Subcommand, Debug)]
pub enum SynthAction {
    /// A contact sheet of a dataset's samples with their joints and mesh drawn over them.
    Preview(PreviewArgs),
}

#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// Samples to make (indices 0 … N − 1).
    #[arg(long)]
    pub count: Option<u64>,
    /// The dataset's seed: sample i depends only on (seed, i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (written as OUT.partial, renamed when complete).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Crop size S in pixels.
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// right, left or both.
    #[arg(long, default_value = "both")]
    pub side: String,
    /// A directory of background photographs (.jpg, .jpeg, .png, searched recursively).
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// i2uv (PNG + safetensors shards) or freihand (FreiHAND's layout).
    #[arg(long, default_value = "i2uv")]
    pub format: String,
    /// Also write a contact sheet, OUT/preview.png.
    #[arg(long)]
    pub preview: bool,
    /// Samples rendered per GPU submission.
    #[arg(long, default_value_t = DEFAULT_BATCH)]
    pub batch: usize,
    /// Probability that a sample has occluders.
    #[arg(long, default_value_t = 0.5)]
    pub occluders: f64,
    /// Probability of a photographic background when --backgrounds is given.
    #[arg(long, default_value_t = DEFAULT_PHOTO_RATE)]
    pub photo_rate: f64,
    /// Share of poses from the synergy sampler; the rest are named gestures (pointing,
    /// victory, grasps, ...).
    #[arg(long, default_value_t = DEFAULT_SYNERGY_RATE)]
    pub synergy_rate: f64,
    /// Probability of skin behind the hand: a face (with hair), an arm or both.
    #[arg(long, default_value_t = DEFAULT_DISTRACTOR_RATE)]
    pub distractor_rate: f64,
    /// Probability that the crop runs past the photo's edge: black beyond it, as `infer` pads
    /// a crop near a photo's border.
    #[arg(long, default_value_t = DEFAULT_EDGE_RATE)]
    pub edge_rate: f64,
    /// Samples per label shard (i2uv format).
    #[arg(long, default_value_t = DEFAULT_SHARD)]
    pub shard_size: usize,
    /// Replace an existing dataset at OUT.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Args, Debug)]
pub struct PreviewArgs {
    /// A dataset directory (i2uv synth, or FreiHAND's layout with --freihand).
    pub dir: PathBuf,
    /// The PNG to write (default DIR/preview.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Samples on the sheet (the first ones).
    #[arg(long, default_value_t = 16)]
    pub count: usize,
    #[arg(long, default_value_t = 4)]
    pub cols: usize,
    /// Read FreiHAND's own layout (no meta.json): {set}_K.json, {set}/rgb/...
    #[arg(long)]
    pub freihand: bool,
    #[arg(long, default_value = "training")]
    pub set: String,
    /// An OBJ with the dataset's topology, for the wireframe (default: the generic hand).
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// The pictures alone, without joints and wireframe.
    #[arg(long)]
    pub plain: bool,
    /// Draw predictions instead of the ground truth: `i2uv eval --dump-pred FILE` on the same
    /// dataset (joints and vertices in camera metres, in the dataset's sample order), or
    /// `--dump-pred-fine FILE` for the fine mesh.
    #[arg(long, conflicts_with = "plain")]
    pub pred: Option<PathBuf>,
}

/// A progress bar on stderr (a line per tenth when stderr is not a terminal).
struct Progress {
    start: Instant,
    last: Instant,
    total: u64,
    tty: bool,
    tenth: u64,
}

impl Progress {
    fn new(total: u64) -> Self {
        Self {
            start: Instant::now(),
            last: Instant::now(),
            total,
            tty: std::io::stderr().is_terminal(),
            tenth: 0,
        }
    }

    fn update(&mut self, done: u64) {
        let now = Instant::now();
        let elapsed = now.duration_since(self.start).as_secs_f64();
        let rate = done as f64 / elapsed.max(1e-9);
        let eta = if done > 0 {
            (self.total - done) as f64 / rate
        } else {
            0.0
        };
        let mut err = std::io::stderr();
        if self.tty {
            if now.duration_since(self.last).as_millis() < 100 && done < self.total {
                return;
            }
            self.last = now;
            let width = 32;
            let filled = (width as u64 * done / self.total.max(1)) as usize;
            let _ = write!(
                err,
                "\r[{}{}] {done}/{} {rate:6.1} samples/s  ETA {}:{:02}  ",
                "#".repeat(filled),
                ".".repeat(width - filled),
                self.total,
                (eta as u64) / 60,
                (eta as u64) % 60
            );
            if done >= self.total {
                let _ = writeln!(err);
            }
            let _ = err.flush();
        } else {
            let tenth = 10 * done / self.total.max(1);
            if tenth > self.tenth {
                self.tenth = tenth;
                let _ = writeln!(err, "{done}/{} samples, {rate:.1} samples/s", self.total);
            }
        }
    }
}

pub fn synth(args: &SynthArgs) -> anyhow::Result<()> {
    match &args.action {
        Some(SynthAction::Preview(p)) => preview(p),
        None => generate(&args.generate),
    }
}

fn generate(a: &GenerateArgs) -> anyhow::Result<()> {
    let count = a
        .count
        .context("--count N is required (or `synth preview DIR`)")?;
    let out = a.out.clone().context("--out DIR is required")?;
    let format: DatasetFormat = a.format.parse()?;
    let mut config = SynthConfig::new(a.seed, a.size);
    config.side = a.side.parse::<SideChoice>()?;
    config.occluder_rate = a.occluders;
    config.photo_rate = a.photo_rate;
    config.synergy_rate = a.synergy_rate;
    config.distractor_rate = a.distractor_rate;
    config.edge_rate = a.edge_rate;
    let photos = match &a.backgrounds {
        Some(dir) => Some(PhotoLibrary::open(dir)?),
        None => None,
    };
    let ctx = GpuContext::new()?;
    let mut generator = Generator::new(&ctx, config, Assets::generic()?, photos, a.batch)?;
    let opts = WriteOptions {
        out: out.clone(),
        count,
        format,
        overwrite: a.overwrite,
        shard_size: a.shard_size,
    };
    eprintln!(
        "i2uv synth: {count} samples of {s}×{s}, seed {}, {} hands, {} format, on {} ({} per submission){}",
        a.seed,
        a.side,
        a.format,
        ctx.info.name,
        generator.batch(),
        match &generator.photos {
            Some(p) => format!(", {} background photographs", p.len()),
            None => String::new(),
        },
        s = a.size,
    );
    let mut bar = Progress::new(count);
    let report = write_dataset(&ctx, &mut generator, &opts, &mut |done, _| bar.update(done))?;
    println!(
        "wrote {} samples to {} in {:.1} s: {:.1} samples/s ({:.1} MB)",
        report.count,
        report.dir.display(),
        report.seconds,
        report.per_second(),
        report.bytes as f64 / 1e6
    );
    if a.preview {
        let sheet = out.join("preview.png");
        write_sheet(&Sheet::of(&out), &sheet)?;
        println!("wrote {}", sheet.display());
    }
    Ok(())
}

fn preview(p: &PreviewArgs) -> anyhow::Result<()> {
    let out = p.out.clone().unwrap_or_else(|| p.dir.join("preview.png"));
    let pred = match &p.pred {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading predictions {}", path.display()))?;
            let pred: FreihandPred = serde_json::from_str(&text).with_context(|| {
                format!(
                    "{}: not a prediction file ([joints, vertices], as `i2uv eval --dump-pred` writes)",
                    path.display()
                )
            })?;
            Some(pred)
        }
        None => None,
    };
    let sheet = Sheet {
        dir: &p.dir,
        freihand: p.freihand,
        set: &p.set,
        template: p.template.as_deref(),
        count: p.count,
        cols: p.cols,
        plain: p.plain,
        pred: pred.as_ref(),
    };
    write_sheet(&sheet, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// A contact sheet of the first `count` samples of a dataset.
pub struct Sheet<'a> {
    pub dir: &'a Path,
    /// FreiHAND's own layout, set `set`.
    pub freihand: bool,
    pub set: &'a str,
    /// An OBJ with the dataset's topology; default the generic hand.
    pub template: Option<&'a Path>,
    pub count: usize,
    pub cols: usize,
    /// The pictures without anything drawn on them.
    pub plain: bool,
    /// Predictions to draw instead of the ground truth.
    pub pred: Option<&'a FreihandPred>,
}

impl<'a> Sheet<'a> {
    /// 16 samples of an i2uv dataset in 4 columns, with their ground truth.
    pub fn of(dir: &'a Path) -> Self {
        Self {
            dir,
            freihand: false,
            set: "training",
            template: None,
            count: 16,
            cols: 4,
            plain: false,
            pred: None,
        }
    }
}

/// Draws `sheet` into a PNG at `out`: each sample with its joints and wireframe (the ground
/// truth's, or the predictions') unless `plain`.
pub fn write_sheet(sheet: &Sheet, out: &Path) -> anyhow::Result<()> {
    let dir = sheet.dir;
    let dataset = if sheet.freihand {
        crate::data::Dataset::open_freihand(dir, sheet.set)?
    } else {
        crate::data::Dataset::open(dir)?
    };
    let mesh: TemplateMesh = match sheet.template {
        Some(obj) => TemplateMesh::read_obj(obj)?,
        None => HandModel::generic()?.template,
    };
    let wire = edges(&mesh.faces);
    // Predictions may carry the fine mesh (`eval --dump-pred-fine`): the template subdivided once.
    let (fine, _) = crate::hand::fine::subdivide(&mesh);
    let fine_wire = edges(&fine.faces);
    let fine_count = fine.vertex_count();
    let count = sheet.count.min(dataset.len());
    if let Some(FreihandPred(joints, vertices)) = sheet.pred {
        if joints.len() < count || vertices.len() < count {
            bail!(
                "the predictions cover {} samples, the sheet shows {count}",
                joints.len().min(vertices.len())
            );
        }
    }
    let mut tiles = Vec::new();
    for i in 0..count {
        let s = dataset.sample(i)?;
        if sheet.plain {
            tiles.push(s.image);
            continue;
        }
        // The depth map and the mask belong to the ground truth's surface.
        let (joints, vertices, depth, mask) = match sheet.pred {
            Some(FreihandPred(j, v)) => {
                if j[i].len() != s.joints3d.len() {
                    bail!(
                        "prediction {i}: {} joints, expected {}",
                        j[i].len(),
                        s.joints3d.len()
                    );
                }
                (&j[i], &v[i], None, None)
            }
            None => (
                &s.joints3d,
                &s.vertices,
                s.depth.as_deref(),
                s.mask.as_ref(),
            ),
        };
        let edges_here: &[[u32; 2]] = if vertices.len() == mesh.vertex_count() {
            &wire
        } else if vertices.len() == fine_count {
            &fine_wire
        } else {
            &[]
        };
        tiles.push(annotate(&Overlay {
            image: &s.image,
            k: &s.k,
            joints,
            vertices,
            edges: edges_here,
            depth,
            mask,
        }));
    }
    anyhow::ensure!(!tiles.is_empty(), "{}: no samples", dir.display());
    write_png(out, &contact_sheet(&tiles, sheet.cols, 4))?;
    Ok(())
}
