//! `i2uv eval`: run the reconstructor over a dataset on disk and score it with [`super::metrics`].
//!
//! Layouts read ([`locate`] resolves `--data DIR`):
//! - i2uv (`i2uv synth`, issue 5): `meta.json` (with `count`, and `shards`), `images/%08d.png`
//!   (the S × S crops), label shards `labels/%05d.safetensors` holding, per sample in order, `K`
//!   [n, 3, 3] (the crop's intrinsics), `joints3d` [n, 21, 3], `vertices` [n, V, 3] (metres,
//!   camera frame) and `side` [n] (0 right, 1 left; any int or float dtype);
//! - FreiHAND (FreiHAND_pub_v2, FreiHAND_pub_v2_eval, and `i2uv synth --format freihand`):
//!   `ROOT/{set}_K.json`, `ROOT/{set}_xyz.json`, `ROOT/{set}_verts.json` beside
//!   `ROOT/{set}/rgb/%08d.jpg`, set `evaluation` or `training`; right hands, except in our own
//!   datasets, whose `scenes.jsonl` records each sample's side.
//!
//! The crop is the whole image (both layouts store hand-centred crops); the wrist depth is taken
//! from the GT, as FreiHAND's protocol gives the root (so unaligned errors measure the network,
//! not a depth prior).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::metrics::{to_f64, Evaluator, Report};
use crate::error::{Error, Result};
use crate::hand::{Intrinsics, Side};
use crate::infer::{preprocess, Camera, Frame, HandReconstructor};
use crate::synth::writer::{FORMAT_FREIHAND, FORMAT_I2UV, META_FILE};

/// One GT sample.
#[derive(Clone, Debug)]
pub struct GtSample {
    pub image: PathBuf,
    pub k: [[f64; 3]; 3],
    pub joints3d: Vec<[f32; 3]>,
    pub vertices: Vec<[f32; 3]>,
    pub side: Side,
    /// The observed depth map (16-bit PNG, [`crate::synth::DEPTH_UNIT`] metres per step), if any.
    pub depth: Option<PathBuf>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))
}

fn tensor_f32(
    path: &Path,
    st: &safetensors::SafeTensors,
    key: &str,
) -> Result<(Vec<usize>, Vec<f32>)> {
    use safetensors::Dtype;
    let t = st
        .tensor(key)
        .map_err(|e| Error::format(path, format!("label '{key}': {e}")))?;
    let b = t.data();
    let data: Vec<f32> = match t.dtype() {
        Dtype::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        Dtype::F64 => b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        Dtype::I32 => b
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        Dtype::I64 => b
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        Dtype::U8 => b.iter().map(|&x| x as f32).collect(),
        Dtype::I8 => b.iter().map(|&x| x as i8 as f32).collect(),
        other => {
            return Err(Error::format(
                path,
                format!("label '{key}': dtype {other:?} not read"),
            ))
        }
    };
    Ok((t.shape().to_vec(), data))
}

fn points(d: &[f32]) -> Vec<[f32; 3]> {
    d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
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
    let mut out = Vec::with_capacity(count);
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
            None => dir.join("labels").join(format!("{shard:05}.safetensors")),
        };
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| Error::format(&path, e.to_string()))?;
        let (ks, k) = tensor_f32(&path, &st, "K")?;
        let (_, j) = tensor_f32(&path, &st, "joints3d")?;
        let (vs, v) = tensor_f32(&path, &st, "vertices")?;
        let (_, side) = tensor_f32(&path, &st, "side")?;
        let n = ks.first().copied().unwrap_or(0);
        let nv = vs.get(1).copied().unwrap_or(0);
        if n == 0 {
            return Err(Error::format(&path, "an empty label shard"));
        }
        if k.len() != 9 * n || j.len() != 63 * n || v.len() != 3 * nv * n || side.len() != n {
            return Err(Error::format(
                &path,
                "label shapes disagree with the sample count",
            ));
        }
        for i in 0..n {
            if out.len() == count {
                break;
            }
            let idx = out.len();
            let kk = &k[9 * i..9 * i + 9];
            out.push(GtSample {
                image: dir.join("images").join(format!("{idx:08}.png")),
                k: [
                    [kk[0] as f64, kk[1] as f64, kk[2] as f64],
                    [kk[3] as f64, kk[4] as f64, kk[5] as f64],
                    [kk[6] as f64, kk[7] as f64, kk[8] as f64],
                ],
                joints3d: points(&j[63 * i..63 * (i + 1)]),
                vertices: points(&v[3 * nv * i..3 * nv * (i + 1)]),
                side: if side[i] >= 0.5 {
                    Side::Left
                } else {
                    Side::Right
                },
                depth: Some(dir.join("depth").join(format!("{idx:08}.png"))).filter(|p| p.exists()),
            });
        }
        shard += 1;
    }
    Ok(out)
}

fn json_list(path: &Path) -> Result<Vec<serde_json::Value>> {
    read_json(path)?
        .as_array()
        .cloned()
        .ok_or_else(|| Error::format(path, "expected a list"))
}

fn json_points(path: &Path, v: &serde_json::Value) -> Result<Vec<[f32; 3]>> {
    let bad = || Error::format(path, "expected lists of 3 numbers");
    v.as_array()
        .ok_or_else(bad)?
        .iter()
        .map(|p| {
            let p = p.as_array().ok_or_else(bad)?;
            if p.len() != 3 {
                return Err(bad());
            }
            let f = |i: usize| p[i].as_f64().map(|x| x as f32).ok_or_else(bad);
            Ok([f(0)?, f(1)?, f(2)?])
        })
        .collect()
}

/// The FreiHAND sets, in the order a dataset root is searched: the benchmark's evaluation set
/// first (FreiHAND_pub_v2_eval's GT), then the training set.
pub const FREIHAND_SETS: [&str; 2] = ["evaluation", "training"];
/// The label files a FreiHAND set needs for scoring: `{set}_{name}.json`.
pub const FREIHAND_LABELS: [&str; 3] = ["K", "xyz", "verts"];

/// One set of a FreiHAND-layout dataset: `root/{set}_K.json`, `root/{set}_xyz.json`,
/// `root/{set}_verts.json` beside `root/{set}/rgb/%08d.jpg` (FreiHAND_pub_v2's layout, and
/// `i2uv synth --format freihand`'s with set `training`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FreihandSet {
    pub root: PathBuf,
    pub set: String,
}

impl FreihandSet {
    pub fn new(root: &Path, set: &str) -> Self {
        Self {
            root: root.to_path_buf(),
            set: set.to_string(),
        }
    }

    /// `root/{set}_{name}.json`.
    pub fn label_file(&self, name: &str) -> PathBuf {
        self.root.join(format!("{}_{name}.json", self.set))
    }

    /// `root/{set}/rgb`.
    pub fn rgb_dir(&self) -> PathBuf {
        self.root.join(&self.set).join("rgb")
    }

    /// What the set needs, with whether it is there.
    fn needed(&self) -> Vec<(PathBuf, bool)> {
        let mut v: Vec<PathBuf> = FREIHAND_LABELS.iter().map(|n| self.label_file(n)).collect();
        v.push(self.rgb_dir());
        v.into_iter()
            .map(|p| {
                let ok = if p.extension().is_some() {
                    p.is_file()
                } else {
                    p.is_dir()
                };
                (p, ok)
            })
            .collect()
    }

    /// Whether any of the set's files is there.
    fn any(&self) -> bool {
        self.needed().iter().any(|(_, ok)| *ok)
    }

    /// An error naming what is missing, when something is.
    fn check(&self) -> Result<()> {
        let missing: Vec<String> = self
            .needed()
            .into_iter()
            .filter(|(_, ok)| !ok)
            .map(|(p, _)| p.display().to_string())
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let hint = if self.set == "evaluation" {
            " (FreiHAND_pub_v2 has no GT for the evaluation set: evaluation_xyz.json and \
             evaluation_verts.json come with FreiHAND_pub_v2_eval)"
        } else {
            ""
        };
        Err(Error::format(
            &self.root,
            format!(
                "FreiHAND set '{}' is incomplete: missing {}{hint}",
                self.set,
                missing.join(", ")
            ),
        ))
    }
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

/// The sides recorded in an `i2uv synth` dataset's `scenes.jsonl` (one line a sample).
fn read_sides(path: &Path) -> Result<Vec<Side>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: serde_json::Value =
                serde_json::from_str(l).map_err(|e| Error::format(path, e.to_string()))?;
            Ok(if v["side"] == "left" {
                Side::Left
            } else {
                Side::Right
            })
        })
        .collect()
}

/// The images of a FreiHAND `rgb` folder (`%08d.jpg`, or `.png`), counted.
fn count_images(rgb: &Path) -> Result<usize> {
    Ok(std::fs::read_dir(rgb)
        .map_err(|e| Error::io(rgb, e))?
        .filter_map(|e| e.ok())
        .filter(|e| {
            let n = e.file_name();
            let n = n.to_string_lossy();
            n.ends_with(".jpg") || n.ends_with(".png")
        })
        .count())
}

/// Reads a FreiHAND-layout set. As in [`crate::synth::reader::Dataset::open_freihand`], when
/// `rgb/` holds a whole multiple of the labels (FreiHAND's training set has four versions of each
/// image), every image is a sample, image i using label i mod n. Hands are right hands unless
/// `sides_from` says otherwise.
pub fn read_freihand(set: &FreihandSet, sides_from: Option<&Path>) -> Result<Vec<GtSample>> {
    set.check()?;
    let (kp, xp, vp) = (
        set.label_file("K"),
        set.label_file("xyz"),
        set.label_file("verts"),
    );
    let (ks, xs, vs) = (json_list(&kp)?, json_list(&xp)?, json_list(&vp)?);
    let n = ks.len();
    if xs.len() != n || vs.len() != n || n == 0 {
        return Err(Error::format(
            &set.root,
            format!(
                "{}: {} K, {} xyz and {} verts entries (must be equal and non-zero)",
                set.set,
                n,
                xs.len(),
                vs.len()
            ),
        ));
    }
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
    let rgb = set.rgb_dir();
    let images = count_images(&rgb)?;
    if images < n {
        return Err(Error::format(
            &rgb,
            format!("{images} images for {n} labels"),
        ));
    }
    let len = if images % n == 0 { images } else { n };
    let mut labels = Vec::with_capacity(n);
    for i in 0..n {
        let k = json_points(&kp, &ks[i])?;
        if k.len() != 3 {
            return Err(Error::format(&kp, format!("entry {i}: K must be 3×3")));
        }
        let joints3d = json_points(&xp, &xs[i])?;
        if joints3d.len() != 21 {
            return Err(Error::format(
                &xp,
                format!("entry {i}: {} joints, expected 21", joints3d.len()),
            ));
        }
        labels.push((
            [0, 1, 2].map(|r| [0, 1, 2].map(|c| k[r][c] as f64)),
            joints3d,
            json_points(&vp, &vs[i])?,
        ));
    }
    Ok((0..len)
        .map(|i| {
            let (k, joints3d, vertices) = &labels[i % n];
            let jpg = rgb.join(format!("{i:08}.jpg"));
            let image = if jpg.exists() {
                jpg
            } else {
                rgb.join(format!("{i:08}.png"))
            };
            GtSample {
                image,
                k: *k,
                joints3d: joints3d.clone(),
                vertices: vertices.clone(),
                side: sides[i % n],
                depth: None,
            }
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
#[derive(Serialize, Default)]
pub struct FreihandPred(pub Vec<Vec<[f32; 3]>>, pub Vec<Vec<[f32; 3]>>);

/// Evaluates `samples` in batches of `batch`; also returns the predictions.
pub fn evaluate(
    rec: &mut HandReconstructor,
    samples: &[GtSample],
    batch: usize,
    mut progress: impl FnMut(usize),
) -> Result<(Report, FreihandPred)> {
    let mut ev = Evaluator::new();
    let mut pred = FreihandPred::default();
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
            pred.0.push(h.joints3d);
            pred.1.push(h.vertices);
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
    let unit = crate::synth::DEPTH_UNIT as f32;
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
