//! The FreiHAND layout (FreiHAND_pub_v2, FreiHAND_pub_v2_eval, and `i2uv synth --format
//! freihand`), read by the training loader and by `eval`:
//! ```text
//! ROOT/{set}/rgb/%08d.jpg        RGB (or .png)
//! ROOT/{set}/mask/%08d.jpg       grey: 255 where the hand is seen (optional)
//! ROOT/{set}_K.json              [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] per sample
//! ROOT/{set}_xyz.json            21 × 3 joints per sample (camera frame, metres)
//! ROOT/{set}_verts.json          V × 3 vertices per sample
//! ROOT/{set}_scale.json          the length of the middle finger's proximal bone (joints 9–10)
//! ROOT/{set}_mano.json           [[pose (24), shape (14), translation (3)]]: i2uv's parameters
//!                                in MANO's place (not MANO: its code reads the file, MANO would not)
//! ```
//! with set `evaluation` or `training` (our own datasets: `training`, beside `meta.json` and
//! `scenes.jsonl`, which records each sample's side; FreiHAND's hands are right hands). When
//! `rgb/` holds a whole multiple of the labels (FreiHAND's training set has four versions of each
//! image), every image is a sample, image i using label i mod n.

use std::path::{Path, PathBuf};

use crate::data::format::read_json;
use crate::error::{Error, Result};
use crate::hand::Side;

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

    /// `root/{set}/mask`.
    pub fn mask_dir(&self) -> PathBuf {
        self.root.join(&self.set).join("mask")
    }

    /// `rgb/%08d.jpg` of sample `i`, as written.
    pub fn jpeg_file(&self, i: usize) -> PathBuf {
        self.rgb_dir().join(format!("{i:08}.jpg"))
    }

    /// The image of sample `i` as read: `rgb/%08d.jpg`, else `rgb/%08d.png`.
    pub fn image_file(&self, i: usize) -> PathBuf {
        let jpg = self.jpeg_file(i);
        if jpg.exists() {
            jpg
        } else {
            self.rgb_dir().join(format!("{i:08}.png"))
        }
    }

    /// The mask of label `label`: `{set}/mask/%08d.jpg` (it may not exist).
    pub fn mask_file(&self, label: usize) -> PathBuf {
        self.mask_dir().join(format!("{label:08}.jpg"))
    }

    /// What the set needs, with whether it is there.
    pub fn needed(&self) -> Vec<(PathBuf, bool)> {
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
    pub fn any(&self) -> bool {
        self.needed().iter().any(|(_, ok)| *ok)
    }

    /// An error naming what is missing, when something is.
    pub fn check(&self) -> Result<()> {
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

/// The labels of a FreiHAND set, one entry per label.
#[derive(Clone, Debug)]
pub struct FreihandLabels {
    pub k: Vec<[[f64; 3]; 3]>,
    pub xyz: Vec<Vec<[f32; 3]>>,
    pub verts: Vec<Vec<[f32; 3]>>,
}

impl FreihandLabels {
    /// Reads `{set}_K.json`, `{set}_xyz.json` and `{set}_verts.json`: as many entries in each
    /// (at least one), 21 joints each.
    pub fn read(set: &FreihandSet) -> Result<Self> {
        let xp = set.label_file("xyz");
        let k: Vec<[[f64; 3]; 3]> = read_json(&set.label_file("K"))?;
        let xyz: Vec<Vec<[f32; 3]>> = read_json(&xp)?;
        let verts: Vec<Vec<[f32; 3]>> = read_json(&set.label_file("verts"))?;
        let n = k.len();
        if xyz.len() != n || verts.len() != n || n == 0 {
            return Err(Error::format(
                &set.root,
                format!(
                    "{}: {} K, {} xyz and {} verts entries (must be equal and non-zero)",
                    set.set,
                    n,
                    xyz.len(),
                    verts.len()
                ),
            ));
        }
        if let Some(i) = xyz.iter().position(|j| j.len() != 21) {
            return Err(Error::format(
                &xp,
                format!("entry {i}: {} joints, expected 21", xyz[i].len()),
            ));
        }
        Ok(Self { k, xyz, verts })
    }

    pub fn len(&self) -> usize {
        self.k.len()
    }

    pub fn is_empty(&self) -> bool {
        self.k.is_empty()
    }

    /// The samples of a set whose `rgb/` holds `images` images: every image when they are a
    /// whole multiple of the labels, else one per label. Fewer images than labels is an error.
    pub fn sample_count(&self, set: &FreihandSet, images: usize) -> Result<usize> {
        let n = self.len();
        if images < n {
            return Err(Error::format(
                set.rgb_dir(),
                format!("{images} images for {n} labels"),
            ));
        }
        Ok(if images % n == 0 { images } else { n })
    }
}

/// The images of a FreiHAND `rgb` folder (`%08d.jpg`, or `.png`), counted.
pub fn count_images(rgb: &Path) -> Result<usize> {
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

/// The sides recorded in an `i2uv synth` dataset's `scenes.jsonl` (one line a sample).
pub fn read_sides(path: &Path) -> Result<Vec<Side>> {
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
