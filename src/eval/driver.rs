//! `i2uv eval`: run the reconstructor over a dataset on disk and score it with [`super::metrics`].
//!
//! Layouts read:
//! - i2uv (`i2uv synth`, issue 5): `meta.json` (with `count`), `images/%08d.png` (the S × S crops),
//!   label shards `labels/%05d.safetensors` holding, per sample in order, `K` [n, 3, 3] (the
//!   crop's intrinsics), `joints3d` [n, 21, 3], `vertices` [n, V, 3] (metres, camera frame) and
//!   `side` [n] (0 right, 1 left; any int or float dtype);
//! - FreiHAND (`--format freihand`, and FreiHAND itself): `rgb/%08d.jpg|png` with `*_K.json`,
//!   `*_xyz.json`, `*_verts.json` lists beside `rgb/` (right hands).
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
    let meta = read_json(&dir.join("meta.json"))?;
    let count = meta["count"]
        .as_u64()
        .ok_or_else(|| Error::format(dir.join("meta.json"), "no 'count'"))?
        as usize;
    let mut out = Vec::with_capacity(count);
    let mut shard = 0;
    while out.len() < count {
        let path = dir.join("labels").join(format!("{shard:05}.safetensors"));
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| Error::format(&path, e.to_string()))?;
        let (ks, k) = tensor_f32(&path, &st, "K")?;
        let (_, j) = tensor_f32(&path, &st, "joints3d")?;
        let (vs, v) = tensor_f32(&path, &st, "vertices")?;
        let (_, side) = tensor_f32(&path, &st, "side")?;
        let n = ks[0];
        let nv = vs.get(1).copied().unwrap_or(0);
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

/// Reads a FreiHAND-layout directory (`rgb/`, `*_K.json`, `*_xyz.json`, `*_verts.json`).
pub fn read_freihand(dir: &Path) -> Result<Vec<GtSample>> {
    let find = |suffix: &str| -> Result<PathBuf> {
        let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut hits: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.ends_with(suffix))
            })
            .collect();
        hits.sort();
        hits.into_iter()
            .next()
            .ok_or_else(|| Error::format(dir, format!("no *{suffix} file")))
    };
    let (kp, xp, vp) = (find("_K.json")?, find("_xyz.json")?, find("_verts.json")?);
    let (ks, xs, vs) = (json_list(&kp)?, json_list(&xp)?, json_list(&vp)?);
    let n = ks.len().min(xs.len()).min(vs.len());
    (0..n)
        .map(|i| {
            let k = json_points(&kp, &ks[i])?;
            if k.len() != 3 {
                return Err(Error::format(&kp, "K must be 3×3"));
            }
            let stem = format!("{i:08}");
            let jpg = dir.join("rgb").join(format!("{stem}.jpg"));
            let image = if jpg.exists() {
                jpg
            } else {
                dir.join("rgb").join(format!("{stem}.png"))
            };
            Ok(GtSample {
                image,
                k: [0, 1, 2].map(|r| [0, 1, 2].map(|c| k[r][c] as f64)),
                joints3d: json_points(&xp, &xs[i])?,
                vertices: json_points(&vp, &vs[i])?,
                side: Side::Right,
                depth: None,
            })
        })
        .collect()
}

/// Reads a dataset of either layout.
pub fn read_dataset(dir: &Path) -> Result<Vec<GtSample>> {
    if dir.join("meta.json").exists() {
        read_i2uv(dir)
    } else if dir.join("rgb").is_dir() {
        read_freihand(dir)
    } else {
        Err(Error::format(
            dir,
            "not a dataset: neither meta.json (i2uv) nor rgb/ (FreiHAND layout)",
        ))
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
    let coarse_faces = rec.model.template.faces.clone();
    let fine_faces = rec.fine.mesh.faces.clone();
    let vc = rec.model.vertex_count();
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
