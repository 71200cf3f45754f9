//! `i2uv eval`: run the reconstructor over a dataset on disk and score it with [`super::metrics`].
//!
//! Layouts read ([`locate`] resolves `--data DIR`):
//! - i2uv (`i2uv synth`): `meta.json` (with `count`, and `shards`), `images/%08d.png`
//!   (the S × S crops), label shards `labels/%05d.safetensors` holding, per sample in order, `K`
//!   `[n, 3, 3]` (the crop's intrinsics), `joints3d` `[n, 21, 3]`, `vertices` `[n, V, 3]` (metres,
//!   camera frame) and `side` `[n]` (0 right, 1 left; any int or float dtype);
//! - FreiHAND (FreiHAND_pub_v2, FreiHAND_pub_v2_eval, and `i2uv synth --format freihand`):
//!   `ROOT/{set}_K.json`, `ROOT/{set}_xyz.json`, `ROOT/{set}_verts.json` beside
//!   `ROOT/{set}/rgb/%08d.jpg`, set `evaluation` or `training`; right hands, except in our own
//!   datasets, whose `scenes.jsonl` records each sample's side.
//!
//! The crop is the whole image (both layouts store hand-centred crops); the wrist depth is taken
//! from the GT, as FreiHAND's protocol gives the root (so unaligned errors measure the network,
//! not a depth prior).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::metrics::{to_f64, Evaluator, Report};
use crate::data::format::{
    depth_file, image_file, shard_file, FORMAT_FREIHAND, FORMAT_I2UV, META_FILE,
};
pub use crate::data::freihand::FreihandSet;
use crate::data::freihand::{count_images, read_sides, FreihandLabels, FREIHAND_SETS};
use crate::data::shards::ShardFile;
use crate::error::{Error, Result};
use crate::hand::{Intrinsics, Side};
use crate::infer::{preprocess, Camera, Frame, HandReconstructor};

/// One GT sample.
#[derive(Clone, Debug)]
pub struct GtSample {
    pub image: PathBuf,
    pub k: [[f64; 3]; 3],
    pub joints3d: Vec<[f32; 3]>,
    pub vertices: Vec<[f32; 3]>,
    pub side: Side,
    /// The observed depth map (16-bit PNG, [`crate::data::format::DEPTH_UNIT`] metres per step), if any.
    pub depth: Option<PathBuf>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    crate::data::format::read_json(path)
}

/// Reads an i2uv-layout dataset.
pub fn read_i2uv(dir: &Path) -> Result<Vec<GtSample>> {
    let meta = read_json(&dir.join(META_FILE))?;
    let count = meta["count"]
        .as_u64()
        .ok_or_else(|| Error::format(dir.join(META_FILE), "no 'count'"))? as usize;
    // the shards meta.json lists (`i2uv synth`), else labels/00000.safetensors, 00001, … in turn
    let listed: Vec<String> = meta["shards"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s["file"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    let mut out = Vec::with_capacity(count.min(1 << 20));
    let mut shard = 0;
    while out.len() < count {
        let path = match listed.get(shard) {
            Some(f) => dir.join(f),
            None if !listed.is_empty() => {
                return Err(Error::format(
                    dir.join(META_FILE),
                    format!("the shards hold {} samples, count is {count}", out.len()),
                ))
            }
            None => dir.join(shard_file(shard)),
        };
        let file = ShardFile::open(&path)?;
        for i in 0..file.len() {
            if out.len() == count {
                break;
            }
            let idx = out.len();
            out.push(GtSample {
                image: dir.join(image_file(idx)),
                k: file.k(i)?,
                joints3d: file.points_row("joints3d", i, Some(21))?,
                vertices: file.points_row("vertices", i, None)?,
                side: file.side(i)?,
                depth: Some(dir.join(depth_file(idx))).filter(|p| p.exists()),
            });
        }
        shard += 1;
    }
    Ok(out)
}

/// What `i2uv eval --data DIR` names, once resolved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DatasetLocation {
    /// An i2uv-layout dataset (`meta.json`, `images/`, `labels/`).
    I2uv(PathBuf),
    /// A FreiHAND-layout set; `sides_from` is the `scenes.jsonl` of an `i2uv synth --format
    /// freihand` dataset, which records each sample's side (FreiHAND's own hands are right).
    Freihand {
        set: FreihandSet,
        sides_from: Option<PathBuf>,
    },
}

fn file_name(p: &Path) -> Option<String> {
    p.file_name().and_then(|n| n.to_str()).map(str::to_owned)
}

/// The `format` of `dir/meta.json`, when there is one ("" when it names none).
fn meta_format(dir: &Path) -> Result<Option<String>> {
    let path = dir.join(META_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let meta = read_json(&path)?;
    Ok(Some(meta["format"].as_str().unwrap_or("").to_string()))
}

/// `dir` as a dataset root, if it is one.
fn at_root(dir: &Path) -> Result<Option<DatasetLocation>> {
    match meta_format(dir)?.as_deref() {
        // hand-written i2uv datasets may leave `format` out
        Some(FORMAT_I2UV) | Some("") => return Ok(Some(DatasetLocation::I2uv(dir.to_path_buf()))),
        Some(FORMAT_FREIHAND) => {
            let set = FreihandSet::new(dir, "training");
            set.check()?;
            let scenes = dir.join("scenes.jsonl");
            return Ok(Some(DatasetLocation::Freihand {
                set,
                sides_from: Some(scenes).filter(|p| p.is_file()),
            }));
        }
        Some(other) => {
            return Err(Error::format(
                dir.join(META_FILE),
                format!("format '{other}': expected {FORMAT_I2UV} or {FORMAT_FREIHAND}"),
            ))
        }
        None => {}
    }
    let present: Vec<FreihandSet> = FREIHAND_SETS
        .iter()
        .map(|s| FreihandSet::new(dir, s))
        .filter(FreihandSet::any)
        .collect();
    if present.is_empty() {
        return Ok(None);
    }
    if let Some(set) = present.iter().find(|s| s.check().is_ok()) {
        return Ok(Some(DatasetLocation::Freihand {
            set: set.clone(),
            sides_from: None,
        }));
    }
    // none complete: say what each lacks
    let why: Vec<String> = present
        .iter()
        .filter_map(|s| s.check().err())
        .map(|e| e.to_string())
        .collect();
    Err(Error::InvalidArgument(why.join("; ")))
}

/// Resolves `--data DIR`: a dataset root (i2uv's, with `meta.json`; FreiHAND's, with
/// `{set}_K.json` … beside `{set}/`), or for convenience a FreiHAND set folder (`training`,
/// `evaluation`), its `rgb` folder, or an i2uv dataset's `images` folder, which resolve to the
/// root. A root holding both FreiHAND sets complete gives the evaluation set.
pub fn locate(dir: &Path) -> Result<DatasetLocation> {
    if !dir.is_dir() {
        return Err(Error::InvalidArgument(format!(
            "{}: no such folder",
            dir.display()
        )));
    }
    if let Some(loc) = at_root(dir)? {
        return Ok(loc);
    }
    // DIR = `images` (i2uv) or `{set}/rgb` (FreiHAND): go up one (from the absolute path, so
    // that `--data rgb` works from inside the set folder)
    let abs = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let name = file_name(&abs);
    let mut set_dir = abs.clone();
    if let (Some(n), Some(parent)) = (name.as_deref(), abs.parent()) {
        if n == "images" && parent.join(META_FILE).is_file() {
            if let Some(loc) = at_root(parent)? {
                return Ok(loc);
            }
        }
        if n == "rgb" {
            set_dir = parent.to_path_buf();
        }
    }
    // DIR = `{set}` (or `{set}/rgb`): the root is its parent
    if let (Some(set), Some(root)) = (file_name(&set_dir), set_dir.parent()) {
        let s = FreihandSet::new(root, &set);
        if meta_format(root)?.as_deref() == Some(FORMAT_FREIHAND) && set == "training" {
            if let Some(loc) = at_root(root)? {
                return Ok(loc);
            }
        }
        if s.label_file("K").is_file() || s.label_file("xyz").is_file() {
            s.check()?;
            return Ok(DatasetLocation::Freihand {
                set: s,
                sides_from: None,
            });
        }
    }
    let d = dir.display();
    Err(Error::InvalidArgument(format!(
        "{d}: not a dataset. Looked for {d}/{META_FILE} (an i2uv dataset) and FreiHAND's layout: \
         {d}/{{evaluation,training}}_{{K,xyz,verts}}.json beside {d}/{{evaluation,training}}/rgb/ \
         (DIR may also be a FreiHAND set folder or its rgb folder, or an i2uv dataset's images \
         folder)"
    )))
}

/// Reads a FreiHAND-layout set (see [`crate::data::freihand`], which the training loader reads
/// through too). Hands are right hands unless `sides_from` says otherwise.
pub fn read_freihand(set: &FreihandSet, sides_from: Option<&Path>) -> Result<Vec<GtSample>> {
    set.check()?;
    let labels = FreihandLabels::read(set)?;
    let n = labels.len();
    let sides = match sides_from {
        Some(p) => {
            let s = read_sides(p)?;
            if s.len() != n {
                return Err(Error::format(
                    p,
                    format!("{} lines for {n} samples", s.len()),
                ));
            }
            s
        }
        None => vec![Side::Right; n],
    };
    let len = labels.sample_count(set, count_images(&set.rgb_dir())?)?;
    Ok((0..len)
        .map(|i| GtSample {
            image: set.image_file(i),
            k: labels.k[i % n],
            joints3d: labels.xyz[i % n].clone(),
            vertices: labels.verts[i % n].clone(),
            side: sides[i % n],
            depth: None,
        })
        .collect())
}

/// Reads a dataset of either layout from `--data DIR` (see [`locate`]).
pub fn read_dataset(dir: &Path) -> Result<Vec<GtSample>> {
    read_location(&locate(dir)?)
}

/// Reads a located dataset.
pub fn read_location(loc: &DatasetLocation) -> Result<Vec<GtSample>> {
    match loc {
        DatasetLocation::I2uv(dir) => read_i2uv(dir),
        DatasetLocation::Freihand { set, sides_from } => read_freihand(set, sides_from.as_deref()),
    }
}

/// Predictions in FreiHAND's submission format: `[xyz_list, verts_list]`.
#[derive(Serialize, Deserialize, Default)]
pub struct FreihandPred(pub Vec<Vec<[f32; 3]>>, pub Vec<Vec<[f32; 3]>>);

/// What [`evaluate`] predicted, sample by sample.
#[derive(Default)]
pub struct Predictions {
    /// The joints and the coarse mesh, as FreiHAND's scripts read them.
    pub freihand: FreihandPred,
    /// SRNet's fine mesh, in the same frame.
    pub vertices_fine: Vec<Vec<[f32; 3]>>,
}

impl Predictions {
    /// The joints with the fine mesh in place of the coarse one, in FreiHAND's format (which
    /// `synth preview --pred` draws).
    pub fn with_fine_mesh(&self) -> FreihandPred {
        FreihandPred(self.freihand.0.clone(), self.vertices_fine.clone())
    }
}

/// Evaluates `samples` in batches of `batch`; also returns the predictions.
pub fn evaluate(
    rec: &mut HandReconstructor,
    samples: &[GtSample],
    batch: usize,
    mut progress: impl FnMut(usize),
) -> Result<(Report, Predictions)> {
    let mut ev = Evaluator::new();
    let mut pred = Predictions::default();
    for chunk in samples.chunks(batch.max(1)) {
        let images = load_images(chunk)?;
        let frames = frames_for(chunk, &images)?;
        let hands = rec.reconstruct(&frames)?;
        for (s, h) in chunk.iter().zip(hands) {
            // A GT mesh of another topology gets F-scores only, aligned by the joints.
            ev.feed(
                &to_f64(&s.joints3d),
                &to_f64(&s.vertices),
                &to_f64(&h.joints3d),
                &to_f64(&h.vertices),
            )?;
            pred.freihand.0.push(h.joints3d);
            pred.freihand.1.push(h.vertices);
            pred.vertices_fine.push(h.vertices_fine);
        }
        progress(chunk.len());
    }
    Ok((ev.report()?, pred))
}

fn load_images(chunk: &[GtSample]) -> Result<Vec<image::RgbaImage>> {
    chunk
        .iter()
        .map(|s| preprocess::load_image(&s.image))
        .collect()
}

/// Frames for GT samples: the whole image as the crop, GT intrinsics and wrist depth.
fn frames_for<'a>(chunk: &[GtSample], images: &'a [image::RgbaImage]) -> Result<Vec<Frame<'a>>> {
    chunk
        .iter()
        .zip(images)
        .map(|(s, img)| {
            Ok(Frame {
                image: img,
                crop: preprocess::crop_for(img.width(), img.height(), None)?,
                side: s.side,
                camera: Some(Camera {
                    intrinsics: intrinsics(s),
                    root_depth: Some(s.joints3d[0][2] as f64),
                }),
            })
        })
        .collect()
}

fn intrinsics(s: &GtSample) -> Intrinsics {
    Intrinsics {
        fx: s.k[0][0],
        fy: s.k[1][1],
        cx: s.k[0][2],
        cy: s.k[1][2],
    }
}

/// Reads a 16-bit depth PNG into metres.
pub fn read_depth(path: &Path) -> Result<(usize, usize, Vec<f32>)> {
    let img = image::open(path)
        .map_err(|e| Error::format(path, format!("depth map: {e}")))?
        .to_luma16();
    let unit = crate::data::format::DEPTH_UNIT as f32;
    Ok((
        img.width() as usize,
        img.height() as usize,
        img.pixels().map(|p| p.0[0] as f32 * unit).collect(),
    ))
}

/// The SR evaluation (paper Table 3) over samples that have an observed depth map.
pub fn evaluate_sr(
    rec: &mut HandReconstructor,
    samples: &[GtSample],
    batch: usize,
    mut progress: impl FnMut(usize),
) -> Result<super::sr::SrScores> {
    use super::sr::{depth_map, SrAccumulator};
    let with_depth: Vec<GtSample> = samples
        .iter()
        .filter(|s| s.depth.is_some())
        .cloned()
        .collect();
    if with_depth.is_empty() {
        return Err(Error::InvalidArgument(
            "no sample has a depth map (depth/%08d.png of an i2uv dataset)".into(),
        ));
    }
    let coarse_faces = rec.model().template.faces.clone();
    let fine_faces = rec.fine().mesh.faces.clone();
    let vc = rec.model().vertex_count();
    let mut acc = SrAccumulator::default();
    for chunk in with_depth.chunks(batch.max(1)) {
        let images = load_images(chunk)?;
        let frames = frames_for(chunk, &images)?;
        let hands = rec.reconstruct(&frames)?;
        for (s, h) in chunk.iter().zip(&hands) {
            let (w, ht, observed) = read_depth(s.depth.as_ref().expect("filtered"))?;
            let k = intrinsics(s);
            let coarse = depth_map(&h.vertices, &coarse_faces, &k, w, ht);
            let fine = depth_map(&h.vertices_fine, &fine_faces, &k, w, ht);
            let back = depth_map(&h.vertices_fine[..vc], &coarse_faces, &k, w, ht);
            acc.feed(&observed, [&coarse, &fine, &back]);
        }
        progress(chunk.len());
    }
    Ok(acc.scores())
}
