//! Skin behind the hand: a face (most with hair) or an arm, as photographs of hands so often
//! have. Without them a render's only skin is the hand, and a network learns "skin = hand".
//!
//! Each distractor lies wholly behind the hand's farthest point, so it changes pixels and never
//! the labels. It is drawn with the occluder meshes (a sphere for a face or hair, a cylinder for
//! an arm) and shaded as skin, by the person's own skin a little changed or by someone else's.

use std::f64::consts::TAU;

use glam::{DAffine3, DMat3, DQuat, DVec3};
use serde::Serialize;

use crate::cpu::Rng;
use crate::hand::Intrinsics;
use crate::synth::assets::f3;
use crate::synth::scene::{
    camera_project, chance, mat4, n, pick, rot, sample_skin, srgb, to_f32, u, Material, Skin,
};

/// At most a face, its hair and an arm.
pub const MAX_DISTRACTORS: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Face,
    Hair,
    Arm,
}

impl Part {
    /// Index of its mesh in [`crate::synth::assets::OCCLUDER_KINDS`].
    pub fn mesh(self) -> usize {
        match self {
            Part::Face | Part::Hair => 0,
            Part::Arm => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Part::Face => "face",
            Part::Hair => "hair",
            Part::Arm => "arm",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Surface {
    Skin(Skin),
    Material(Material),
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Distractor {
    pub part: Part,
    pub centre: [f32; 3],
    /// A bound on the nearest depth any of it reaches (metres); beyond the hand's farthest
    /// point.
    pub near_z: f32,
    /// Unit mesh → camera (column-major 4 × 4) and the inverse-transpose for normals.
    #[serde(skip)]
    pub model: [[f32; 4]; 4],
    #[serde(skip)]
    pub normal: [[f32; 4]; 4],
    pub surface: Surface,
}

/// sRGB hair colours: black, browns, blond, red, grey.
const HAIR: [[f64; 3]; 7] = [
    [22.0, 18.0, 16.0],
    [48.0, 32.0, 24.0],
    [86.0, 58.0, 38.0],
    [128.0, 94.0, 60.0],
    [186.0, 148.0, 96.0],
    [128.0, 62.0, 34.0],
    [150.0, 146.0, 140.0],
];

/// Gap between the hand's farthest point and a distractor's nearest (metres).
const MIN_GAP: f64 = 0.03;

fn distractor(
    part: Part,
    linear: DMat3,
    centre: DVec3,
    near_z: f64,
    surface: Surface,
) -> Distractor {
    Distractor {
        part,
        centre: f3(centre),
        near_z: near_z as f32,
        model: mat4(DAffine3::from_mat3_translation(linear, centre)),
        normal: mat4(DAffine3::from_mat3(linear.inverse().transpose())),
        surface,
    }
}

/// The skin of the person whose hand it is (a little lighter or darker, as faces and forearms
/// are) or, with probability `1 − own`, someone else's.
fn skin_of(rng: &mut Rng, hand: &Skin, own: f64) -> Skin {
    if chance(rng, own) {
        let k = (0.07 * n(rng)).exp() as f32;
        Skin {
            albedo: hand.albedo.map(|c| c * k),
            palm: hand.palm.map(|c| c * k),
            ..*hand
        }
    } else {
        sample_skin(rng)
    }
}

fn hair(rng: &mut Rng) -> Material {
    let base = srgb(HAIR[pick(rng, [0.3, 0.25, 0.15, 0.1, 0.1, 0.05, 0.05])]);
    let k = (0.15 * n(rng)).exp();
    let albedo = base.map(|c| (c * k).min(1.0));
    Material {
        albedo: to_f32(albedo),
        albedo2: to_f32(albedo.map(|c| c * u(rng, 0.5, 0.8))),
        pattern: 3,
        pattern_scale: u(rng, 6.0, 14.0) as f32,
        specular: u(rng, 0.05, 0.3) as f32,
        shininess: u(rng, 20.0, 60.0) as f32,
    }
}

/// The distractors of one sample: none with probability `1 − rate`, else a face, an arm or both.
/// `vertices`: the hand's (camera frame); `k`: the crop's intrinsics.
pub fn sample_distractors(
    rng: &mut Rng,
    rate: f64,
    skin: &Skin,
    vertices: &[[f32; 3]],
    k: &Intrinsics,
) -> Vec<Distractor> {
    if vertices.is_empty() || !chance(rng, rate) {
        return Vec::new();
    }
    let project = camera_project(k);
    let far = vertices
        .iter()
        .map(|v| v[2] as f64)
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for &v in vertices {
        let q = project(v);
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    let centre_px = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let extent_px = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    // A point of the picture near the hand at depth z: part of the distractor shows beside the
    // hand, part is hidden behind it.
    let place = |rng: &mut Rng, z: f64| {
        let angle = u(rng, 0.0, TAU);
        let d = u(rng, 0.15, 0.8) * extent_px;
        let p = [
            centre_px[0] + d * angle.cos(),
            centre_px[1] + d * angle.sin(),
        ];
        DVec3::new((p[0] - k.cx) * z / k.fx, (p[1] - k.cy) * z / k.fy, z)
    };

    let which = pick(rng, [0.45, 0.35, 0.2]);
    let mut out = Vec::with_capacity(MAX_DISTRACTORS);
    if which != 1 {
        let radii = DVec3::new(0.075, 0.1, 0.09) * u(rng, 0.85, 1.15);
        let turn = rot(DVec3::Z, 0.25 * n(rng))
            * rot(DVec3::Y, 0.4 * n(rng))
            * rot(DVec3::X, 0.2 * n(rng));
        let face_skin = skin_of(rng, skin, 0.65);
        let hair = chance(rng, 0.85).then(|| {
            // Wider, higher (image up is −y) and behind: a hairline, the sides, the face free.
            let offset = turn * DVec3::new(0.0, -0.25 * radii.y, 0.35 * radii.z);
            (radii * DVec3::new(1.08, 1.08, 1.0), offset, hair(rng))
        });
        // Most often close behind the hand, as a hand held up before its own face.
        let mut near = far + MIN_GAP + 0.5 * u(rng, 0.0, 1.0).powi(2);
        let mut centre = place(rng, near + radii.max_element());
        if let Some((r, offset, _)) = &hair {
            let hair_near = centre.z + offset.z - r.max_element();
            if hair_near < near {
                centre.z += near - hair_near;
                near = centre.z - radii.max_element();
            }
        }
        out.push(distractor(
            Part::Face,
            turn * DMat3::from_diagonal(radii),
            centre,
            near,
            Surface::Skin(face_skin),
        ));
        if let Some((r, offset, material)) = hair {
            let c = centre + offset;
            out.push(distractor(
                Part::Hair,
                turn * DMat3::from_diagonal(r),
                c,
                c.z - r.max_element(),
                Surface::Material(material),
            ));
        }
    }
    if which != 0 {
        let radius = u(rng, 0.03, 0.05);
        let half = u(rng, 0.2, 0.45);
        let heading = u(rng, 0.0, TAU);
        let tilt = (0.3 * n(rng)).clamp(-0.6, 0.6);
        let axis = DVec3::new(
            heading.cos() * tilt.cos(),
            heading.sin() * tilt.cos(),
            tilt.sin(),
        );
        let turn = DMat3::from_quat(DQuat::from_rotation_arc(DVec3::Z, axis));
        let reach = radius + half * tilt.sin().abs();
        let near = far + u(rng, MIN_GAP, 0.5);
        let centre = place(rng, near + reach);
        let arm_skin = skin_of(rng, skin, 0.7);
        out.push(distractor(
            Part::Arm,
            turn * DMat3::from_diagonal(DVec3::new(radius, radius, half)),
            centre,
            near,
            Surface::Skin(arm_skin),
        ));
    }
    out
}
