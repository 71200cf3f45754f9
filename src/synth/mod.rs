//! Synthetic training and test data: posed hands rendered offscreen on the GPU, with ground truth
//! for every part of the method (docs/conventions.md §3–4).
//!
//! One sample is a function of `(seed, index)` alone ([`scene::Scene::sample`]): the side, pose and
//! shape of the hand; a perspective camera looking at it; a square crop around the projected hand
//! (its larger side about 3/4 of the crop, jittered in size and position); skin tone, one to three
//! coloured lights plus hemispherical ambient; a procedural or photographic background; a forearm
//! (sometimes in a sleeve), random occluders in front of the hand and skin behind it (a face or
//! an arm: [`distractors`]); colour jitter; motion blur, JPEG compression and, when asked, the
//! photo's edge inside the crop ([`camera_fx`], on the CPU after the readback). The
//! [`render::Renderer`] draws many samples per submission into an atlas of tiles (a scene pass
//! writing the picture and the hand's depth and visibility, and a composite pass that blurs,
//! grades and adds sensor noise), with one readback per batch.
//!
//! Conventions of a sample ([`sample::Sample`]):
//! - camera frame OpenCV (x right, y down, z forward), metres; pixel centres at integer
//!   coordinates; `K` is the intrinsics of the S × S crop itself, so `uv = K · X / Z` directly;
//! - `vertices` (coarse template topology), `vertices_fine` ([`crate::hand::FineHand`], with its
//!   surface detail, the mesh that is drawn), `joints3d` = the template's regressor applied to
//!   `vertices` (docs/conventions.md §4, FreiHAND order), `joints2d` their projection;
//! - `pose` (24 = global axis-angle + 21 joint angles) and `shape` (14 factors, [`shape_vector`])
//!   with `translation` reproduce the vertices exactly: `vertices = HandModel::pose(pose, shape,
//!   side).vertices + translation`;
//! - `mask`: 255 where the hand is seen, 128 where it is hidden by an occluder or the forearm, 0
//!   elsewhere; `depth`: the hand's depth Z (metres, amodal: behind occluders too), 0 off the hand.
//!
//! On disk ([`writer`]): `meta.json`, `images/%08d.png`, `masks/%08d.png`, `depth/%08d.png`
//! (16-bit, [`DEPTH_UNIT`] metres per step), label shards `labels/%05d.safetensors`, and
//! `scenes.jsonl`; or FreiHAND's layout (`--format freihand`). A dataset is written into
//! `DIR.partial` and renamed when complete, `meta.json` last, so a partial one is never read.
//! The formats and their readers are [`crate::data`]; [`preview`] draws contact sheets;
//! [`live`] serves samples to the training loader as they are rendered, with no files.

pub mod assets;
pub mod camera_fx;
pub mod distractors;
pub mod live;
pub mod photos;
pub mod preview;
pub mod render;
pub mod sample;
pub mod scene;
pub mod writer;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::hand::{HandModel, HandShape, DEFAULT_SYNERGY_RATE};

pub use crate::data::format::{
    side_code, side_from_code, SideChoice, DEPTH_UNIT, MASK_HIDDEN, MASK_VISIBLE,
};
pub use assets::Assets;
pub use photos::PhotoLibrary;
pub use render::Renderer;
pub use sample::{Generator, Sample};
pub use scene::Scene;
pub use writer::{write_dataset, DatasetFormat, WriteOptions, WriteReport};

/// Bumped whenever the same (seed, index) would give a different sample.
pub const GENERATOR_VERSION: u32 = 2;

/// Share of samples on a photograph when photographs are given (`--photo-rate`).
pub const DEFAULT_PHOTO_RATE: f64 = 0.6;

/// Share of samples with skin behind the hand (`--distractor-rate`).
pub const DEFAULT_DISTRACTOR_RATE: f64 = 0.35;

/// Share of crops that run past the photo's edge (`--edge-rate`): none unless asked, so that the
/// default scene settings, and the held-out sets made with them, stay as they were.
pub const DEFAULT_EDGE_RATE: f64 = 0.0;

/// What a generator makes; everything else about a sample is drawn from (seed, index).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    pub seed: u64,
    /// Crop size S in pixels (16 ..= 1024).
    pub size: usize,
    pub side: SideChoice,
    /// Probability that a sample has at least one occluder.
    pub occluder_rate: f64,
    /// Probability of a photographic background when photographs are given.
    pub photo_rate: f64,
    /// Share of poses from the synergy sampler; the rest are named gestures
    /// ([`HandPose::natural`](crate::hand::HandPose::natural)).
    pub synergy_rate: f64,
    /// Probability of skin behind the hand: a face, an arm or both
    /// ([`distractors`]).
    pub distractor_rate: f64,
    /// Probability that the crop runs past the photo's edge, black beyond it as `infer` pads
    /// ([`PhotoEdge`](crate::synth::camera_fx::PhotoEdge)).
    pub edge_rate: f64,
}

impl SynthConfig {
    pub fn new(seed: u64, size: usize) -> Self {
        Self {
            seed,
            size,
            side: SideChoice::Both,
            occluder_rate: 0.5,
            photo_rate: DEFAULT_PHOTO_RATE,
            synergy_rate: DEFAULT_SYNERGY_RATE,
            distractor_rate: DEFAULT_DISTRACTOR_RATE,
            edge_rate: DEFAULT_EDGE_RATE,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if !(16..=1024).contains(&self.size) {
            return Err(Error::InvalidArgument(format!(
                "synthetic crop size {} must be in 16..=1024",
                self.size
            )));
        }
        for (name, p) in [
            ("occluder rate", self.occluder_rate),
            ("photo rate", self.photo_rate),
            ("synergy rate", self.synergy_rate),
            ("distractor rate", self.distractor_rate),
            ("edge rate", self.edge_rate),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(Error::InvalidArgument(format!(
                    "{name} {p} must be in [0, 1]"
                )));
            }
        }
        Ok(())
    }
}

/// The 14 shape factors in a fixed order: scale, palm length, width, thickness, the five finger
/// lengths (thumb … little), the five finger thicknesses.
pub fn shape_vector(s: &HandShape) -> [f32; 14] {
    let mut v = [0.0; 14];
    v[0] = s.scale;
    v[1] = s.palm_length;
    v[2] = s.palm_width;
    v[3] = s.palm_thickness;
    v[4..9].copy_from_slice(&s.finger_length);
    v[9..14].copy_from_slice(&s.finger_thickness);
    v
}

/// The inverse of [`shape_vector`].
pub fn shape_from_vector(v: &[f32]) -> Result<HandShape> {
    if v.len() != 14 {
        return Err(Error::InvalidArgument(format!(
            "a shape vector has 14 numbers, {} given",
            v.len()
        )));
    }
    let mut s = HandShape {
        scale: v[0],
        palm_length: v[1],
        palm_width: v[2],
        palm_thickness: v[3],
        ..HandShape::default()
    };
    s.finger_length.copy_from_slice(&v[4..9]);
    s.finger_thickness.copy_from_slice(&v[9..14]);
    Ok(s)
}

/// 64-bit FNV-1a, for content hashes that must not change between builds.
#[derive(Clone, Copy, Debug)]
pub struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }

    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// A hash of a template's topology, texture coordinates, rest positions and rig (hex): two
/// datasets with the same hash were made from the same hand.
pub fn template_hash(model: &HandModel) -> Result<String> {
    let mut h = Fnv::default();
    let t = &model.template;
    for p in &t.positions {
        h.write(bytemuck::cast_slice(p));
    }
    for p in &t.uvs {
        h.write(bytemuck::cast_slice(p));
    }
    for f in t.faces.iter().chain(&t.face_uvs) {
        h.write(bytemuck::cast_slice(f));
    }
    h.write(&model.rig.to_bytes()?);
    Ok(format!("{:016x}", h.finish()))
}

/// The random stream for one aspect (`what`) of sample `index` of a dataset with `seed`: each
/// aspect has its own stream, so changing how one is drawn leaves the others as they were.
pub(crate) fn stream(seed: u64, index: u64, what: u64) -> crate::cpu::Rng {
    crate::cpu::Rng::new(crate::cpu::mix64(
        crate::cpu::mix64(seed ^ 0x5eed_0000_0000_0000)
            ^ crate::cpu::mix64((index.wrapping_add(1) << 8) | what),
    ))
}
