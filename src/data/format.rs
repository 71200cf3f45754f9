//! What a dataset on disk is made of: file names, `meta.json`, and the values stored in masks,
//! depth maps and side labels. The writer (`synth::writer`) and every reader
//! ([`super::Dataset`], `eval::driver`) take them from here.
//!
//! i2uv layout:
//! ```text
//! DIR/meta.json                  what made it (see [`Meta`]); written last
//! DIR/images/%08d.png            S × S RGB
//! DIR/masks/%08d.png             S × S grey: 255 hand seen, 128 hand hidden by an occluder or the forearm, 0 other
//! DIR/depth/%08d.png             S × S 16-bit grey: the hand's depth Z in units of DEPTH_UNIT (20 µm), 0 off the hand
//! DIR/labels/%05d.safetensors    label shards (tensors in `super::shards::LABEL_TENSORS`)
//! DIR/scenes.jsonl               one line per sample: skin tone, lights, background, occluders, ...
//! ```
//! The FreiHAND layout is described in [`super::freihand`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hand::Side;

pub const META_FILE: &str = "meta.json";
pub const SCENES_FILE: &str = "scenes.jsonl";
/// `meta.json`'s `format` of the two layouts.
pub const FORMAT_I2UV: &str = "i2uv-synth";
pub const FORMAT_FREIHAND: &str = "freihand";

/// Metres per step of the 16-bit depth PNGs (20 µm: 0 … 1.31 m).
pub const DEPTH_UNIT: f64 = 2e-5;

/// Mask values in `masks/*.png`.
pub const MASK_VISIBLE: u8 = 255;
pub const MASK_HIDDEN: u8 = 128;

/// `images/%08d.png` of sample `i`, relative to the dataset.
pub fn image_file(i: usize) -> String {
    format!("images/{i:08}.png")
}

/// `masks/%08d.png` of sample `i`.
pub fn mask_file(i: usize) -> String {
    format!("masks/{i:08}.png")
}

/// `depth/%08d.png` of sample `i`.
pub fn depth_file(i: usize) -> String {
    format!("depth/{i:08}.png")
}

/// `labels/%05d.safetensors`, the `k`-th label shard.
pub fn shard_file(k: usize) -> String {
    format!("labels/{k:05}.safetensors")
}

/// The sibling directory a dataset is written into before it is complete.
pub fn partial_dir(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    out.with_file_name(name)
}

pub fn side_code(side: Side) -> i32 {
    match side {
        Side::Right => 0,
        Side::Left => 1,
    }
}

pub fn side_from_code(code: i32) -> Result<Side> {
    match code {
        0 => Ok(Side::Right),
        1 => Ok(Side::Left),
        other => Err(Error::InvalidArgument(format!(
            "side code {other}: 0 (right) or 1 (left)"
        ))),
    }
}

/// Which hands a dataset holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SideChoice {
    Right,
    Left,
    Both,
}

impl std::str::FromStr for SideChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "right" => Ok(Self::Right),
            "left" => Ok(Self::Left),
            "both" => Ok(Self::Both),
            other => Err(Error::InvalidArgument(format!(
                "side '{other}': right, left or both"
            ))),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardMeta {
    pub file: String,
    pub start: u64,
    pub count: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemplateMeta {
    pub name: String,
    pub hash: String,
    pub vertices: usize,
    pub fine_vertices: usize,
    pub faces: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackgroundsMeta {
    pub files: usize,
    /// Hash of the file names and sizes.
    pub fingerprint: String,
}

/// `meta.json`. Nothing in it depends on the machine or the time: the same command gives the
/// same file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub format: String,
    pub generator: String,
    pub generator_version: u32,
    pub crate_version: String,
    pub seed: u64,
    pub count: u64,
    pub size: usize,
    pub side: SideChoice,
    pub occluder_rate: f64,
    pub photo_rate: f64,
    /// Share of synergy poses (older datasets: the default).
    #[serde(default = "default_synergy_rate")]
    pub synergy_rate: f64,
    /// Share of samples with skin behind the hand (older datasets had none).
    #[serde(default)]
    pub distractor_rate: f64,
    /// Share of crops that run past the photo's edge (older datasets had none).
    #[serde(default)]
    pub edge_rate: f64,
    pub backgrounds: Option<BackgroundsMeta>,
    pub template: TemplateMeta,
    pub render_batch: usize,
    #[serde(default)]
    pub shards: Vec<ShardMeta>,
    pub depth_unit_m: f64,
    pub mask_visible: u8,
    pub mask_hidden: u8,
    pub conventions: String,
    pub files: BTreeMap<String, String>,
    #[serde(default)]
    pub tensors: BTreeMap<String, String>,
}

fn default_synergy_rate() -> f64 {
    crate::hand::DEFAULT_SYNERGY_RATE
}

/// A JSON file, parsed; errors name the file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))
}
