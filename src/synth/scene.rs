//! Scene sampling: everything random about one sample, drawn from (seed, index) alone.
//!
//! The hand: side, a pose as people make them (a named gesture with noise, or one from the hand's
//! synergies: [`HandPose::natural`]), a random shape. Its view: mostly "upright" (any turn about the finger axis, a moderate tilt, any roll),
//! sometimes a uniformly random orientation, never with the forearm pointing at the camera. The
//! camera: a 640 × 480 pinhole with fx in 480–1150 px and a slightly jittered principal point; the
//! hand centre at 0.28–0.85 m, anywhere in the image (so crops are off-axis as real crops are).
//! The crop: a square around the projected hand whose larger side is 0.75 (±8 %, in 0.6–0.9)
//! of the crop, shifted by up to most of the free room but never cutting the hand.

use std::f64::consts::{PI, TAU};

use glam::{DAffine3, DMat3, DQuat, DVec3};
use serde::Serialize;

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::hand::pose::random_rotation;
use crate::hand::skinning::mirror_points;
use crate::hand::{CropBox, HandPose, HandShape, Intrinsics, Side};
use crate::synth::assets::{
    d3, f3, mottle, normals_of, smoothstep, tube_triangles, Assets, Vertex, TUBE_SEGMENTS,
    TUBE_VERTICES,
};
use crate::synth::camera_fx::{CameraFx, PhotoEdge};
use crate::synth::distractors::{sample_distractors, Distractor};
use crate::synth::photos::{mean_linear, PhotoCrop, PhotoLibrary};
use crate::synth::{stream, SideChoice, SynthConfig};

/// Size of the virtual full camera image.
pub const CAMERA_WIDTH: f64 = 640.0;
pub const CAMERA_HEIGHT: f64 = 480.0;
/// Near and far planes of the renderer (metres).
pub const NEAR: f32 = 0.02;
pub const FAR: f32 = 10.0;
/// Length of the drawn forearm beyond the hand's cut (metres).
const ARM_LENGTH: f64 = 0.28;

/// A directional light: `dir` points from the surface toward the light (camera frame).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Light {
    pub dir: [f32; 3],
    /// Linear RGB radiance.
    pub colour: [f32; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Skin {
    /// 0 (lightest) … 1 (darkest) along the tone palette.
    pub tone: f32,
    /// Linear RGB albedos of the back of the hand, the palm and the nails.
    pub albedo: [f32; 3],
    pub palm: [f32; 3],
    pub nail: [f32; 3],
    pub specular: f32,
    pub shininess: f32,
    /// Wrap lighting (a cheap stand-in for subsurface scattering).
    pub wrap: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BackgroundKind {
    Gradient,
    Noise,
    Stripes,
    Shapes,
    Clutter,
    Photo,
}

impl BackgroundKind {
    pub fn code(self) -> f32 {
        self as u32 as f32
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Background {
    pub kind: BackgroundKind,
    /// Linear RGB palette.
    pub palette: [[f32; 3]; 4],
    /// Kind-specific parameters (see `shaders/synth_composite.wgsl`).
    pub params: [f32; 4],
    pub seed: u32,
    pub photo: Option<PhotoCrop>,
    /// Mean linear colour (tints the ambient light).
    pub mean: [f32; 3],
    /// Shapes / blobs: (centre, half size), (cos, sin of the rotation, rounding, ring), colour.
    #[serde(skip)]
    pub items: Vec<[[f32; 4]; 3]>,
    /// Shapes: dark outlines (0 or 1).
    pub outline: f32,
}

/// Most shapes or blobs a background holds.
pub const MAX_ITEMS: usize = 16;

/// A surface that is not skin: occluders and sleeves.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Material {
    pub albedo: [f32; 3],
    pub albedo2: [f32; 3],
    /// 0 plain, 1 stripes, 2 checks, 3 noise.
    pub pattern: u32,
    /// Pattern cycles per unit of the object's local coordinates.
    pub pattern_scale: f32,
    pub specular: f32,
    pub shininess: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Occluder {
    /// Index into [`crate::synth::assets::OCCLUDER_KINDS`].
    pub kind: usize,
    pub centre: [f32; 3],
    /// Bounding radius (metres).
    pub radius: f32,
    /// Object → camera (column-major 4 × 4) and the inverse-transpose for normals.
    #[serde(skip)]
    pub model: [[f32; 4]; 4],
    #[serde(skip)]
    pub normal: [[f32; 4]; 4],
    pub material: Material,
}

/// Colour jitter and sensor effects applied by the composite pass.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Grade {
    /// White balance (per-channel gains).
    pub white: [f32; 3],
    pub saturation: f32,
    /// Hue rotation (radians).
    pub hue: f32,
    /// Exposure gain.
    pub gain: f32,
    pub contrast: f32,
    pub gamma: f32,
    /// Standard deviation of the added noise (display units).
    pub noise: f32,
    pub vignette: f32,
    /// Spread t of the 3 × 3 blur [t/2, 1 − t, t/2]² (0 … 0.5): a lens's softness.
    pub blur: f32,
}

impl Grade {
    /// The 3 × 3 colour matrix (rows): hue rotation and saturation about the luma axis, then
    /// white balance.
    pub fn matrix(&self) -> [[f32; 3]; 3] {
        // YIQ: rotate the chroma plane by `hue`, scale it by `saturation`.
        let to = DMat3::from_cols_array(&[
            0.299, 0.596, 0.211, 0.587, -0.274, -0.523, 0.114, -0.322, 0.312,
        ]);
        let back = to.inverse();
        let (s, c) = (self.hue as f64).sin_cos();
        let k = self.saturation as f64;
        let chroma =
            DMat3::from_cols_array(&[1.0, 0.0, 0.0, 0.0, k * c, k * s, 0.0, -k * s, k * c]);
        let w = DMat3::from_diagonal(DVec3::new(
            self.white[0] as f64,
            self.white[1] as f64,
            self.white[2] as f64,
        ));
        let m = w * back * chroma * to;
        let r = |i: usize| [m.col(0)[i] as f32, m.col(1)[i] as f32, m.col(2)[i] as f32];
        [r(0), r(1), r(2)]
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Look {
    pub skin: Skin,
    pub lights: Vec<Light>,
    /// Ambient light from above and below (image up / down), linear RGB.
    pub ambient: [[f32; 3]; 2],
    pub background: Background,
    pub occluders: Vec<Occluder>,
    /// Skin behind the hand (a face, hair, an arm).
    pub distractors: Vec<Distractor>,
    /// The forearm's bend at the wrist (flexion, deviation; radians).
    pub arm_bend: [f32; 2],
    pub sleeve: Option<Material>,
    pub grade: Grade,
    /// Motion blur and JPEG, applied after the readback.
    pub camera_fx: CameraFx,
    /// The photo's edge inside the crop (`--edge-rate`), applied last.
    pub photo_edge: PhotoEdge,
}

/// One sample's scene: labels (camera frame) and everything the renderer draws.
#[derive(Clone, Debug)]
pub struct Scene {
    pub index: u64,
    pub side: Side,
    /// Joint angles, and `global` such that [`crate::hand::HandModel::pose`] + `translation`
    /// gives the camera-frame vertices.
    pub pose: HandPose,
    /// The named gesture the pose was drawn from, or `"synergy"` ([`HandPose::natural`]).
    pub gesture: &'static str,
    pub shape: HandShape,
    pub translation: [f32; 3],
    /// The full virtual camera and the crop in its pixels.
    pub camera: Intrinsics,
    pub crop: CropBox,
    /// Intrinsics of the S × S crop.
    pub k: Intrinsics,
    pub size: usize,
    /// Coarse and fine (with detail) vertices, camera frame, metres.
    pub vertices: Vec<[f32; 3]>,
    pub vertices_fine: Vec<[f32; 3]>,
    /// The regressor's 21 joints of `vertices`.
    pub joints: Vec<[f32; 3]>,
    pub look: Look,
    /// Render vertices: the fine hand, then the forearm tube, then the sleeve tube.
    pub mesh: Vec<Vertex>,
    /// The background photograph's crop as S × S RGBA (sRGB), when the background is a photo.
    pub photo_rgba: Option<Vec<u8>>,
}

pub(super) fn srgb(c: [f64; 3]) -> [f64; 3] {
    c.map(|x| {
        let x = x / 255.0;
        if x <= 0.04045 {
            x / 12.92
        } else {
            ((x + 0.055) / 1.055).powf(2.4)
        }
    })
}

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

pub(super) fn to_f32(c: [f64; 3]) -> [f32; 3] {
    c.map(|x| x as f32)
}

/// HSV (h in turns) → linear RGB.
fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let h = h.rem_euclid(1.0) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    srgb([(r + m) * 255.0, (g + m) * 255.0, (b + m) * 255.0])
}

pub(super) fn u(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.next_f64()
}

pub(super) fn n(rng: &mut Rng) -> f64 {
    rng.normal() as f64
}

pub(super) fn chance(rng: &mut Rng, p: f64) -> bool {
    rng.next_f64() < p
}

pub(super) fn pick<const N: usize>(rng: &mut Rng, weights: [f64; N]) -> usize {
    let total: f64 = weights.iter().sum();
    let mut x = rng.next_f64() * total;
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    N - 1
}

/// sRGB skin tones from very light to very dark (the palette a tone interpolates).
const SKIN_TONES: [[f64; 3]; 11] = [
    [255.0, 226.0, 208.0],
    [247.0, 210.0, 186.0],
    [238.0, 192.0, 164.0],
    [226.0, 174.0, 140.0],
    [208.0, 152.0, 116.0],
    [186.0, 130.0, 94.0],
    [162.0, 108.0, 76.0],
    [138.0, 90.0, 62.0],
    [112.0, 72.0, 50.0],
    [88.0, 57.0, 40.0],
    [64.0, 43.0, 32.0],
];

pub(super) fn sample_skin(rng: &mut Rng) -> Skin {
    let tone = rng.next_f64();
    let x = tone * (SKIN_TONES.len() - 1) as f64;
    let i = (x.floor() as usize).min(SKIN_TONES.len() - 2);
    let a = srgb(SKIN_TONES[i]);
    let b = srgb(SKIN_TONES[i + 1]);
    let mut albedo = lerp3(a, b, x - i as f64);
    // Undertone: redder, yellower, a little brighter or darker.
    let bright = (0.05 * n(rng)).exp();
    let jitter = [0.03 * n(rng), 0.025 * n(rng), 0.04 * n(rng)];
    for k in 0..3 {
        albedo[k] *= bright * (1.0 + jitter[k]);
    }
    // Palms and the volar side of the fingers carry less melanin: lighter and pinker, the more
    // so the darker the skin.
    let palm = lerp3(albedo, srgb([236.0, 190.0, 172.0]), 0.12 + 0.45 * tone);
    let nail = lerp3(albedo, srgb([240.0, 208.0, 200.0]), 0.45 + 0.25 * tone);
    Skin {
        tone: tone as f32,
        albedo: to_f32(albedo),
        palm: to_f32(palm),
        nail: to_f32(nail),
        specular: u(rng, 0.03, 0.14) as f32,
        shininess: u(rng, 10.0, 40.0) as f32,
        wrap: u(rng, 0.25, 0.5) as f32,
    }
}

/// A light colour: a colour temperature (warm … cool), sometimes a tint of any hue, at most
/// `max_tint` saturated (a strongly tinted key light paints the skin green or blue).
fn light_colour(rng: &mut Rng, tint_chance: f64, max_tint: f64) -> [f64; 3] {
    let c = if chance(rng, tint_chance) {
        hsv(rng.next_f64(), u(rng, 0.1, max_tint), 1.0)
    } else {
        lerp3([1.0, 0.8, 0.6], [0.8, 0.88, 1.0], rng.next_f64())
    };
    // Normalised between luma and the largest channel: a tinted light is not a blinding one.
    let luma = 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    let peak = c[0].max(c[1]).max(c[2]);
    c.map(|x| x / (0.5 * luma + 0.5 * peak).max(1e-3))
}

fn unit(v: DVec3) -> [f32; 3] {
    f3(v.normalize_or(DVec3::NEG_Z))
}

fn sample_lights(rng: &mut Rng) -> Vec<Light> {
    let count = 1 + pick(rng, [0.35, 0.4, 0.25]);
    let mut lights = Vec::with_capacity(count);
    // The key light comes from the camera's side of the hand.
    let key = DVec3::new(0.8 * n(rng), -0.4 + 0.6 * n(rng), -u(rng, 0.3, 1.2));
    let strength = u(rng, 1.1, 2.0);
    let c = light_colour(rng, 0.12, 0.3);
    lights.push(Light {
        dir: unit(key),
        colour: to_f32(c.map(|x| x * strength)),
    });
    for _ in 1..count {
        // Fill and rim lights: any direction.
        let dir = DVec3::new(n(rng), n(rng), n(rng) - 0.3);
        let strength = u(rng, 0.15, 0.8);
        let c = light_colour(rng, 0.4, 0.5);
        lights.push(Light {
            dir: unit(dir),
            colour: to_f32(c.map(|x| x * strength)),
        });
    }
    lights
}

fn palette(rng: &mut Rng) -> [[f32; 3]; 4] {
    let h0 = rng.next_f64();
    let spread = if chance(rng, 0.3) { 0.5 } else { 0.12 };
    let vivid = chance(rng, 0.25);
    [0; 4].map(|_| {
        let h = h0 + spread * n(rng);
        let s = if vivid {
            u(rng, 0.3, 0.9)
        } else {
            u(rng, 0.0, 0.6).powi(2)
        };
        let v = u(rng, 0.08, 0.95);
        to_f32(hsv(h, s, v))
    })
}

fn sample_background(
    rng: &mut Rng,
    config: &SynthConfig,
    photos: Option<&mut PhotoLibrary>,
) -> Result<(Background, Option<Vec<u8>>)> {
    let palette = palette(rng);
    let seed = rng.next_u64() as u32;
    let photo = match photos {
        Some(lib) if !lib.is_empty() && chance(rng, config.photo_rate) => {
            let crop = PhotoCrop {
                photo: (rng.next_f64() * lib.len() as f64) as usize % lib.len(),
                scale: u(rng, 0.3, 1.0),
                at: [rng.next_f64(), rng.next_f64()],
                flip: chance(rng, 0.5),
            };
            let rgba = lib.render(&crop, config.size)?;
            Some((crop, rgba))
        }
        _ => None,
    };
    if let Some((crop, rgba)) = photo {
        // A photo may be dimmed or tinted toward the palette a little.
        let params = [u(rng, 0.0, 0.25) as f32, u(rng, 0.7, 1.1) as f32, 0.0, 0.0];
        let mean = mean_linear(&rgba);
        return Ok((
            Background {
                kind: BackgroundKind::Photo,
                palette,
                params,
                seed,
                photo: Some(crop),
                mean,
                items: Vec::new(),
                outline: 0.0,
            },
            Some(rgba),
        ));
    }
    let kind = match pick(rng, [0.15, 0.2, 0.15, 0.2, 0.3]) {
        0 => BackgroundKind::Gradient,
        1 => BackgroundKind::Noise,
        2 => BackgroundKind::Stripes,
        3 => BackgroundKind::Shapes,
        _ => BackgroundKind::Clutter,
    };
    let params = match kind {
        // angle, spot strength, spot x, spot y
        BackgroundKind::Gradient => [
            u(rng, 0.0, TAU),
            u(rng, 0.0, 1.0),
            rng.next_f64(),
            rng.next_f64(),
        ],
        // frequency, warp, octaves, contrast
        BackgroundKind::Noise => [
            u(rng, 2.0, 12.0),
            u(rng, 0.0, 1.0),
            (3 + pick(rng, [1.0, 1.0, 1.0])) as f64,
            u(rng, 0.6, 1.6),
        ],
        // angle, frequency, softness, plaid
        BackgroundKind::Stripes => [
            u(rng, 0.0, PI),
            u(rng, 3.0, 28.0),
            u(rng, 0.0, 0.5),
            if chance(rng, 0.35) { 1.0 } else { 0.0 },
        ],
        // count, size, softness, outline
        BackgroundKind::Shapes => [
            u(rng, 6.0, MAX_ITEMS as f64).floor(),
            u(rng, 0.5, 1.6),
            u(rng, 0.0, 0.01),
            if chance(rng, 0.3) { 1.0 } else { 0.0 },
        ],
        // count, blur, size, grain
        BackgroundKind::Clutter | BackgroundKind::Photo => [
            u(rng, 8.0, MAX_ITEMS as f64).floor(),
            u(rng, 0.3, 1.0),
            u(rng, 0.5, 1.5),
            u(rng, 0.0, 1.0),
        ],
    };
    let mut items = Vec::new();
    if matches!(kind, BackgroundKind::Shapes | BackgroundKind::Clutter) {
        for i in 0..params[0] as usize {
            let angle = u(rng, 0.0, TAU);
            // Shapes: discs (full rounding), boxes (little), rings (hollow discs).
            let (centre, size, rounding, ring, colour) = if kind == BackgroundKind::Shapes {
                let r = (0.04 + 0.18 * rng.next_f64()) * params[1];
                let form = pick(rng, [0.4, 0.4, 0.2]);
                let (size, rounding) = match form {
                    1 => (
                        [r * u(rng, 0.5, 1.5), r * u(rng, 0.3, 1.0)],
                        u(rng, 0.0, 0.3),
                    ),
                    _ => ([r, r], 1.0),
                };
                let shade = u(rng, 0.6, 1.4) as f32;
                let c = palette[1 + i % 3].map(|x| (x * shade).min(1.0));
                let centre = [u(rng, -0.1, 1.1), u(rng, -0.1, 1.1)];
                (centre, size, rounding, (form == 2) as u8 as f64, c)
            } else {
                let size = [
                    (0.05 + 0.25 * rng.next_f64()) * params[2],
                    (0.05 + 0.25 * rng.next_f64()) * params[2],
                ];
                let shade = u(rng, 0.5, 1.3) as f32;
                let c = palette[i % 4].map(|x| (x * shade).min(1.0));
                (
                    [u(rng, -0.15, 1.15), u(rng, -0.15, 1.15)],
                    size,
                    1.0,
                    0.0,
                    c,
                )
            };
            items.push([
                [
                    centre[0] as f32,
                    centre[1] as f32,
                    size[0] as f32,
                    size[1] as f32,
                ],
                [
                    angle.cos() as f32,
                    angle.sin() as f32,
                    rounding as f32,
                    ring as f32,
                ],
                [colour[0], colour[1], colour[2], 0.0],
            ]);
        }
    }
    let mut mean = [0.0f32; 3];
    for c in &palette {
        for k in 0..3 {
            mean[k] += 0.25 * c[k];
        }
    }
    Ok((
        Background {
            kind,
            palette,
            params: params.map(|x| x as f32),
            seed,
            photo: None,
            mean,
            items,
            outline: if kind == BackgroundKind::Shapes {
                params[3] as f32
            } else {
                0.0
            },
        },
        None,
    ))
}

fn sample_material(rng: &mut Rng, fabric: bool) -> Material {
    let h = rng.next_f64();
    let (s, v) = if fabric && chance(rng, 0.6) {
        (u(rng, 0.0, 0.35), u(rng, 0.05, 0.7))
    } else {
        (u(rng, 0.0, 0.9), u(rng, 0.1, 0.9))
    };
    let albedo = hsv(h, s, v);
    let albedo2 = if chance(rng, 0.5) {
        hsv(h + 0.5, s, u(rng, 0.1, 0.95))
    } else {
        hsv(rng.next_f64(), u(rng, 0.0, 0.8), u(rng, 0.1, 0.95))
    };
    let pattern = pick(rng, [0.45, 0.2, 0.2, 0.15]) as u32;
    let (specular, shininess) = if fabric {
        (u(rng, 0.01, 0.06), u(rng, 4.0, 12.0))
    } else {
        (u(rng, 0.02, 0.7), u(rng, 8.0, 150.0))
    };
    Material {
        albedo: to_f32(albedo),
        albedo2: to_f32(albedo2),
        pattern,
        pattern_scale: u(rng, 1.5, 6.0) as f32,
        specular: specular as f32,
        shininess: shininess as f32,
    }
}

fn sample_grade(rng: &mut Rng) -> Grade {
    Grade {
        white: [0; 3].map(|_| (0.05 * n(rng)).exp() as f32),
        saturation: u(rng, 0.75, 1.25) as f32,
        hue: (0.04 * n(rng)) as f32,
        gain: (0.2 * n(rng)).clamp(-0.5, 0.5).exp() as f32,
        contrast: u(rng, 0.85, 1.2) as f32,
        gamma: u(rng, 0.85, 1.15) as f32,
        noise: u(rng, 0.0, 0.025) as f32,
        vignette: if chance(rng, 0.4) {
            u(rng, 0.1, 0.4) as f32
        } else {
            0.0
        },
        blur: if chance(rng, 0.3) {
            u(rng, 0.35, 0.5)
        } else {
            u(rng, 0.2, 0.35)
        } as f32,
    }
}

/// Rotation about `axis` by `angle`.
pub(super) fn rot(axis: DVec3, angle: f64) -> DMat3 {
    DMat3::from_axis_angle(axis, angle)
}

pub(super) fn mat4(m: DAffine3) -> [[f32; 4]; 4] {
    let a = m.matrix3;
    let t = m.translation;
    [
        [a.x_axis.x as f32, a.x_axis.y as f32, a.x_axis.z as f32, 0.0],
        [a.y_axis.x as f32, a.y_axis.y as f32, a.y_axis.z as f32, 0.0],
        [a.z_axis.x as f32, a.z_axis.y as f32, a.z_axis.z as f32, 0.0],
        [t.x as f32, t.y as f32, t.z as f32, 1.0],
    ]
}

/// The canonical view: palm toward the camera (right hand), fingers up.
fn upright() -> DMat3 {
    DMat3::from_cols(DVec3::Z, DVec3::Y, DVec3::NEG_X)
}

const MIRROR: DMat3 = DMat3::from_cols(DVec3::NEG_X, DVec3::Y, DVec3::Z);

impl Scene {
    /// Sample `index` of the dataset `config` describes. Depends on nothing else (the photo
    /// library only through its sorted file list).
    pub fn sample(
        assets: &Assets,
        config: &SynthConfig,
        photos: Option<&mut PhotoLibrary>,
        index: u64,
    ) -> Result<Self> {
        let seed = config.seed;
        let model = &assets.model;
        let s = config.size as f64;

        let mut rng = stream(seed, index, 1);
        let side = match config.side {
            SideChoice::Right => Side::Right,
            SideChoice::Left => Side::Left,
            SideChoice::Both => {
                if chance(&mut rng, 0.5) {
                    Side::Left
                } else {
                    Side::Right
                }
            }
        };

        let mut rng = stream(seed, index, 2);
        let (mut pose, gesture) =
            HandPose::natural(&mut rng, &model.rig.dofs, config.synergy_rate)?;

        let mut rng = stream(seed, index, 3);
        let shape = HandShape::random(&mut rng);

        // The view: a rotation of the (mirrored, for a left hand) template into the camera.
        let mut rng = stream(seed, index, 4);
        let arm_local = match side {
            Side::Right => assets.arm.axis,
            Side::Left => MIRROR * assets.arm.axis,
        };
        let mut view = DMat3::IDENTITY;
        for attempt in 0..32 {
            view = if chance(&mut rng, 0.15) {
                let g = random_rotation(&mut rng);
                DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(
                    g[0] as f64,
                    g[1] as f64,
                    g[2] as f64,
                )))
            } else {
                let yaw = u(&mut rng, -PI, PI);
                let pitch = (0.45 * n(&mut rng)).clamp(-1.2, 1.2);
                let roll = if chance(&mut rng, 0.5) {
                    u(&mut rng, -PI, PI)
                } else {
                    0.6 * n(&mut rng)
                };
                rot(DVec3::Z, roll) * rot(DVec3::X, pitch) * rot(DVec3::Y, yaw) * upright()
            };
            // The forearm must not point at the camera (it would hide the hand).
            if (view * arm_local).z > -0.55 || attempt == 31 {
                break;
            }
        }
        let global = match side {
            Side::Right => view,
            Side::Left => MIRROR * view * MIRROR,
        };
        let g = DQuat::from_mat3(&global).to_scaled_axis();
        pose.global = [g.x as f32, g.y as f32, g.z as f32];
        let posed = model.pose(&pose, &shape, side)?;

        let fx = u(&mut rng, 480.0, 1150.0);
        let camera = Intrinsics {
            fx,
            fy: fx * (1.0 + 0.004 * n(&mut rng)),
            cx: 0.5 * CAMERA_WIDTH + 5.0 * n(&mut rng),
            cy: 0.5 * CAMERA_HEIGHT + 5.0 * n(&mut rng),
        };
        let depth = (u(&mut rng, 0.28f64.ln(), 0.85f64.ln())).exp();
        let px = u(&mut rng, 0.12, 0.88) * CAMERA_WIDTH;
        let py = u(&mut rng, 0.12, 0.88) * CAMERA_HEIGHT;
        let target = DVec3::new(
            (px - camera.cx) * depth / camera.fx,
            (py - camera.cy) * depth / camera.fy,
            depth,
        );
        let centre = posed.keypoints.iter().fold(DVec3::ZERO, |a, &k| a + d3(k))
            / posed.keypoints.len() as f64;
        let t = target - centre;
        let add = |v: &[[f32; 3]]| -> Vec<[f32; 3]> { v.iter().map(|&p| f3(d3(p) + t)).collect() };
        let vertices = add(&posed.vertices);
        let fine_local = assets.fine.pose(model, &pose, &shape, side, true)?;
        let vertices_fine = add(&fine_local);
        let joints = model.regress(&vertices)?;
        if vertices_fine.iter().any(|p| p[2] < 0.05) {
            return Err(Error::InvalidArgument(format!(
                "sample {index}: the hand reaches behind the camera"
            )));
        }

        // The crop around the projected hand.
        let mut rng = stream(seed, index, 5);
        let project = |p: &[f32; 3]| {
            let z = p[2] as f64;
            [
                camera.fx * p[0] as f64 / z + camera.cx,
                camera.fy * p[1] as f64 / z + camera.cy,
            ]
        };
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &vertices_fine {
            let q = project(p);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let ratio = (0.75 * (0.08 * n(&mut rng)).exp()).clamp(0.6, 0.9);
        let size = extent / ratio;
        let mut corner = [0.0; 2];
        for k in 0..2 {
            // Keep the hand one output pixel inside the crop.
            let free = (0.5 * (size - (hi[k] - lo[k])) - size / s).max(0.0);
            let shift = (0.45 * n(&mut rng)).clamp(-0.9, 0.9) * free;
            corner[k] = 0.5 * (lo[k] + hi[k]) + shift - 0.5 * size;
        }
        let crop = CropBox {
            x0: corner[0],
            y0: corner[1],
            size,
        };
        let k = Intrinsics {
            fx: camera.fx * s / size,
            fy: camera.fy * s / size,
            cx: (camera.cx - crop.x0) * s / size,
            cy: (camera.cy - crop.y0) * s / size,
        };

        let skin = sample_skin(&mut stream(seed, index, 6));
        let lights = sample_lights(&mut stream(seed, index, 7));
        let (background, photo_rgba) =
            sample_background(&mut stream(seed, index, 8), config, photos)?;
        let mut rng = stream(seed, index, 7 | 0x80);
        let strength = u(&mut rng, 0.08, 0.35) as f32;
        let tint = background.mean;
        let luma = (0.2126 * tint[0] + 0.7152 * tint[1] + 0.0722 * tint[2]).max(1e-3);
        let sky: [f32; 3] = [0, 1, 2].map(|c| strength * (0.4 + 0.6 * tint[c] / luma).min(2.0));
        let ambient = [sky, sky.map(|x| 0.55 * x)];

        let occluders = sample_occluders(
            &mut stream(seed, index, 9),
            config,
            &vertices,
            &camera_project(&k),
        );
        let distractors = sample_distractors(
            &mut stream(seed, index, 13),
            config.distractor_rate,
            &skin,
            &vertices_fine,
            &k,
        );
        let mut rng = stream(seed, index, 10);
        let arm_bend = [
            (0.25 * n(&mut rng)).clamp(-0.5, 0.5) as f32,
            (0.12 * n(&mut rng)).clamp(-0.3, 0.3) as f32,
        ];
        let sleeve_start = u(&mut rng, 0.015, 0.12);
        let sleeve_radius = u(&mut rng, 1.2, 1.5);
        let sleeve = chance(&mut rng, 0.55).then(|| sample_material(&mut rng, true));
        let mut grade = sample_grade(&mut stream(seed, index, 11));
        // Auto-exposure, as a camera meters the subject: the skin's key-lit brightness is kept
        // below a drawn ceiling, so light skin is not blown out to white.
        let mut rng = stream(seed, index, 12);
        let ceiling = u(&mut rng, 0.55, 1.0) as f32;
        let luma = |c: [f32; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
        let lit = luma(skin.albedo)
            * (luma(lights[0].colour)
                + 0.5 * lights[1..].iter().map(|l| luma(l.colour)).sum::<f32>()
                + luma(ambient[0]));
        if lit * grade.gain > ceiling {
            grade.gain = ceiling / lit.max(1e-4);
        }
        let camera_fx = CameraFx::sample(&mut rng, config.size);
        let to_crop = |v: f64, k: usize| (v - corner[k]) * s / size;
        let photo_edge = PhotoEdge::sample(
            &mut stream(seed, index, 14),
            config.edge_rate,
            [
                to_crop(lo[0], 0),
                to_crop(lo[1], 1),
                to_crop(hi[0], 0),
                to_crop(hi[1], 1),
            ],
            config.size,
        );

        let look = Look {
            skin,
            lights,
            ambient,
            background,
            occluders,
            distractors,
            arm_bend,
            sleeve,
            grade,
            camera_fx,
            photo_edge,
        };

        let mesh = build_mesh(
            assets,
            &pose,
            &shape,
            side,
            t,
            &vertices_fine,
            arm_bend,
            sleeve.map(|_| (sleeve_start, sleeve_radius)),
        )?;

        Ok(Self {
            index,
            side,
            pose,
            gesture,
            shape,
            translation: f3(t),
            camera,
            crop,
            k,
            size: config.size,
            vertices,
            vertices_fine,
            joints,
            look,
            mesh,
            photo_rgba,
        })
    }

    /// Projection with the crop intrinsics (crop pixels, centres at integers).
    pub fn project(&self, p: [f32; 3]) -> [f64; 2] {
        camera_project(&self.k)(p)
    }

    /// A short JSON description of the scene (for `scenes.jsonl`); `photo` names the
    /// background photograph.
    pub fn summary(&self, photo: Option<&str>) -> serde_json::Value {
        let l = &self.look;
        let hex = |c: [f32; 3]| {
            let b = c.map(|x| {
                let x = x.clamp(0.0, 1.0);
                let e = if x <= 0.003_130_8 {
                    12.92 * x
                } else {
                    1.055 * x.powf(1.0 / 2.4) - 0.055
                };
                (e * 255.0).round() as u8
            });
            format!("#{:02x}{:02x}{:02x}", b[0], b[1], b[2])
        };
        let mut description = serde_json::json!({
            "index": self.index,
            "side": self.side,
            "pose": self.gesture,
            "skin_tone": round3(l.skin.tone),
            "skin": hex(l.skin.albedo),
            "lights": l.lights.len(),
            "background": l.background.kind,
            "photo": photo,
            "occluders": l.occluders.iter().map(|o| crate::synth::assets::OCCLUDER_KINDS[o.kind]).collect::<Vec<_>>(),
            "distractors": l.distractors.iter().map(|d| d.part.name()).collect::<Vec<_>>(),
            "sleeve": l.sleeve.is_some(),
            "blur": round3(l.grade.blur),
            "motion": round3(l.camera_fx.motion_px),
            "jpeg": l.camera_fx.jpeg_quality,
            "hand_depth": round3(self.joints[0][2]),
        });
        // Only where there is one, so that datasets without it read as they always have.
        if !l.photo_edge.is_none() {
            description["photo_edge"] = serde_json::json!(l.photo_edge.margins.map(round3));
        }
        description
    }
}

fn round3(x: f32) -> f64 {
    (x as f64 * 1000.0).round() / 1000.0
}

pub(super) fn camera_project(k: &Intrinsics) -> impl Fn([f32; 3]) -> [f64; 2] + '_ {
    move |p| {
        let z = p[2] as f64;
        [k.fx * p[0] as f64 / z + k.cx, k.fy * p[1] as f64 / z + k.cy]
    }
}

/// Occluders in front of the hand: each aimed at a random point of the hand, between it and
/// the camera (sometimes touching it, as a held object would), sized against the hand and
/// shrunk until it hides at most about half of it.
fn sample_occluders(
    rng: &mut Rng,
    config: &SynthConfig,
    vertices: &[[f32; 3]],
    project: &impl Fn([f32; 3]) -> [f64; 2],
) -> Vec<Occluder> {
    if !chance(rng, config.occluder_rate) {
        return Vec::new();
    }
    let count = 1 + pick(rng, [0.6, 0.3, 0.1]);
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for &v in vertices {
        lo = lo.min(d3(v));
        hi = hi.max(d3(v));
    }
    let extent = (hi - lo).length();
    let projected: Vec<[f64; 2]> = vertices.iter().map(|&v| project(v)).collect();
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let kind = pick(rng, [0.3, 0.3, 0.3, 0.1]);
        let aim = d3(vertices[(rng.next_f64() * vertices.len() as f64) as usize % vertices.len()]);
        let mut radius = extent * u(rng, 0.12, 0.35);
        let along = u(rng, 0.55, 0.97);
        let lateral = DVec3::new(n(rng), n(rng), 0.0);
        let rotation = {
            let g = random_rotation(rng);
            DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(
                g[0] as f64,
                g[1] as f64,
                g[2] as f64,
            )))
        };
        let dims = match kind {
            0 => DVec3::new(u(rng, 0.7, 1.0), u(rng, 0.7, 1.0), u(rng, 0.7, 1.0)),
            1 => DVec3::new(u(rng, 0.3, 1.0), u(rng, 0.3, 1.0), u(rng, 0.3, 1.0)).normalize(),
            2 => {
                let r = u(rng, 0.2, 0.5);
                DVec3::new(r, r, 1.0)
            }
            _ => DVec3::ONE,
        };
        let material = sample_material(rng, false);
        let mut centre = DVec3::ZERO;
        for _ in 0..5 {
            centre = aim * along + lateral * (0.5 * radius);
            if centre.z < radius + 0.06 {
                centre *= (radius + 0.06) / centre.z.max(1e-3);
            }
            // Share of the hand's vertices behind the occluder's projected bounding circle.
            let c = project(f3(centre));
            let edge = project(f3(centre + DVec3::X * radius));
            let r_px = (edge[0] - c[0]).abs();
            let hidden = projected
                .iter()
                .zip(vertices)
                .filter(|(q, v)| {
                    (q[0] - c[0]).hypot(q[1] - c[1]) < r_px
                        && (v[2] as f64) > centre.z - 0.5 * radius
                })
                .count();
            if (hidden as f64) < 0.5 * vertices.len() as f64 {
                break;
            }
            radius *= 0.75;
        }
        let linear = rotation * DMat3::from_diagonal(dims * radius);
        let model = DAffine3::from_mat3_translation(linear, centre);
        let normal = DAffine3::from_mat3(linear.inverse().transpose());
        out.push(Occluder {
            kind,
            centre: f3(centre),
            radius: radius as f32,
            model: mat4(model),
            normal: mat4(normal),
            material,
        });
    }
    out
}

/// The render vertices of one sample: the fine hand (normals, palm side, nails, creases), the
/// forearm and the sleeve tube (zero-size when there is no sleeve).
#[allow(clippy::too_many_arguments)]
fn build_mesh(
    assets: &Assets,
    pose: &HandPose,
    shape: &HandShape,
    side: Side,
    translation: DVec3,
    fine: &[[f32; 3]],
    arm_bend: [f32; 2],
    sleeve: Option<(f64, f64)>,
) -> Result<Vec<Vertex>> {
    let model = &assets.model;
    let arm = &assets.arm;
    let faces = &assets.fine.mesh.faces;
    let normals = match side {
        Side::Right => normals_of(fine, faces.iter().copied()),
        Side::Left => normals_of(fine, faces.iter().map(|f| [f[0], f[2], f[1]])),
    };
    let detail = assets.fine.detail_offsets(pose);
    let mut mesh = Vec::with_capacity(fine.len() + 2 * TUBE_VERTICES);
    for (i, (&p, &nrm)) in fine.iter().zip(&normals).enumerate() {
        let d = detail[i];
        mesh.push(Vertex {
            pos: p,
            normal: nrm,
            local: assets.fine.mesh.positions[i],
            attr: [
                assets.palmness[i],
                (d / 0.5e-3).clamp(0.0, 1.0) as f32,
                (-d / 1.5e-3).clamp(0.0, 1.0) as f32,
                assets.mottle[i],
            ],
        });
    }
    // The forearm rides on the wrist joint: its shape map and transform, after the bend.
    let skel = model.skeleton(pose, shape)?;
    // Per segment, the blend of the shape maps its start's skin weights give (so the forearm
    // keeps the hand's proportions at the wrist), then the wrist's transform.
    let blend = |weights: &[(usize, f64)]| {
        let (mut m, mut t, mut total) = (DMat3::ZERO, DVec3::ZERO, 0.0);
        for &(b, w) in weights {
            m += skel.shape_maps[b].matrix3 * w;
            t += skel.shape_maps[b].translation * w;
            total += w;
        }
        if total > 0.0 {
            skel.transforms[0] * DAffine3::from_mat3_translation(m / total, t / total)
        } else {
            skel.transforms[0] * skel.shape_maps[0]
        }
    };
    let maps: Vec<DAffine3> = arm.attach_weights.iter().map(|w| blend(w)).collect();
    let mean_map = {
        let all: Vec<(usize, f64)> = arm.attach_weights.iter().flatten().copied().collect();
        blend(&all)
    };
    let bend = arm.across * arm_bend[0] as f64 + arm.normal * arm_bend[1] as f64;
    let volar = -model.rig.bind_frames[0].y_axis;
    let tube_tris = || {
        tube_triangles().into_iter().map(move |f| match side {
            Side::Right => f,
            Side::Left => [f[0], f[2], f[1]],
        })
    };
    let end = arm.cut + ARM_LENGTH;
    let rigid = |rest: &[DVec3]| -> Vec<DVec3> {
        let posed: Vec<[f32; 3]> = rest
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                let map = if rest.len() == TUBE_SEGMENTS || i < TUBE_VERTICES - 1 {
                    &maps[i % TUBE_SEGMENTS]
                } else {
                    &mean_map
                };
                f3(map.transform_point3(p))
            })
            .collect();
        mirror_points(posed, side)
            .into_iter()
            .map(|p| d3(p) + translation)
            .collect()
    };
    // The hand is skinned (its shape follows the palm's too), the forearm rigid on the wrist:
    // each segment of the tube is shifted by the difference at its start, so the first ring
    // lies on the posed hand's skin and the rest keep their shape relative to it.
    let start_rigid = rigid(&arm.attach_rest);
    let shift: Vec<DVec3> = arm
        .attach
        .iter()
        .zip(&start_rigid)
        .map(|((f, b), &r)| {
            let on_skin = (0..3).fold(DVec3::ZERO, |acc, k| acc + d3(fine[f[k] as usize]) * b[k]);
            on_skin - r
        })
        .collect();
    let mean_shift = shift.iter().fold(DVec3::ZERO, |a, &b| a + b) / shift.len() as f64;
    let mut tube = |rest: Vec<DVec3>, skin: bool| {
        let posed: Vec<[f32; 3]> = rigid(&rest)
            .into_iter()
            .enumerate()
            .map(|(i, p)| {
                let s = shift
                    .get(i % TUBE_SEGMENTS)
                    .filter(|_| i < TUBE_VERTICES - 1);
                f3(p + *s.unwrap_or(&mean_shift))
            })
            .collect();
        let tube_normals = normals_of(&posed, tube_tris());
        for ((p, nrm), r) in posed.iter().zip(&tube_normals).zip(&rest) {
            let rel = *r - arm.wrist;
            let palm = if skin {
                let radial = rel - arm.axis * rel.dot(arm.axis);
                smoothstep(-0.1, 0.7, radial.normalize_or_zero().dot(volar)) as f32
            } else {
                0.0
            };
            mesh.push(Vertex {
                pos: *p,
                normal: *nrm,
                // Sleeve patterns are laid out in units of 5 cm.
                local: if skin { f3(*r) } else { f3(rel / 0.05) },
                attr: [palm, 0.0, 0.0, if skin { mottle(f3(*r)) } else { 0.0 }],
            });
        }
    };
    tube(arm.tube(None, end, 1.0, bend), true);
    match sleeve {
        Some((start, k)) => tube(arm.tube(Some(arm.cut + start), end, k, bend), false),
        None => tube(vec![arm.wrist; TUBE_VERTICES], false),
    }
    Ok(mesh)
}
