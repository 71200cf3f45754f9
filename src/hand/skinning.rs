//! The articulated hand: shape, forward kinematics, linear blend skinning, keypoints, mirroring.
//!
//! For shape `β` each joint `b` gets a rest-space affine map `S_b(x) = j'_b + A_b (x − j_b)`,
//! `A_b = scale · F_b · diag(across, across, along) · F_bᵀ` in the joint's frame `F_b` (palm bones:
//! width, thickness, length; finger bones: thickness, thickness, length). Joints follow their parent
//! (`j'_k = S_parent(j_k)`), vertices blend the maps with their skin weights. For pose `θ` the
//! world transform of joint `k` is `G_k = G_parent ∘ Rot(j'_k, R_k)` with `R_k` the product of its
//! degrees of freedom (in `DOF_NAMES` order, the first outermost) about axes of its rest frame, and
//! `G_root` the global rotation about the wrist. A vertex is `Σ_b w_b G_b(v')` (linear blend
//! skinning), a keypoint `G_{joint}(S_{joint}(k_rest))`. A left hand is the mirror image (x → −x)
//! of the right hand with the same pose and shape, with its triangles' winding reversed so normals
//! still point outward.

use std::path::Path;

use glam::{DAffine3, DMat3, DQuat, DVec3};

use crate::error::{Error, Result};
use crate::hand::obj::TemplateMesh;
use crate::hand::pose::{HandPose, HandShape};
use crate::hand::rig::Rig;

/// File names of a template directory (weights/hand/).
pub const TEMPLATE_OBJ: &str = "generic-hand.obj";
pub const TEMPLATE_RIG: &str = "generic-hand-rig.safetensors";

const EMBEDDED_OBJ: &str = include_str!("../../weights/hand/generic-hand.obj");
const EMBEDDED_RIG: &[u8] = include_bytes!("../../weights/hand/generic-hand-rig.safetensors");

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    #[default]
    Right,
    Left,
}

impl std::str::FromStr for Side {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "right" | "r" => Ok(Side::Right),
            "left" | "l" => Ok(Side::Left),
            other => Err(Error::InvalidArgument(format!(
                "side '{other}': right or left"
            ))),
        }
    }
}

/// The skeleton of one shaped, posed hand.
#[derive(Clone, Debug)]
pub struct Skeleton {
    /// Rest-space shape maps `S_b`.
    pub shape_maps: Vec<DAffine3>,
    /// World transforms `G_b` (shaped rest → posed), right-handed (before any mirroring).
    pub transforms: Vec<DAffine3>,
    /// Posed joint centres.
    pub joints: Vec<DVec3>,
    /// Posed FreiHAND keypoints (the skeleton's, not the regressor's).
    pub keypoints: Vec<DVec3>,
}

/// A posed hand.
#[derive(Clone, Debug)]
pub struct PosedHand {
    pub side: Side,
    pub vertices: Vec<[f32; 3]>,
    /// The 21 FreiHAND keypoints of the skeleton.
    pub keypoints: Vec<[f32; 3]>,
    /// All rig joint centres.
    pub joints: Vec<[f32; 3]>,
}

/// Template + rig: everything needed to pose and shape a hand.
#[derive(Clone, Debug)]
pub struct HandModel {
    pub template: TemplateMesh,
    pub rig: Rig,
    skin: Vec<Vec<(usize, f64)>>,
}

fn to_f32(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

pub(crate) fn to_d(v: [f32; 3]) -> DVec3 {
    DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

/// Rotation `r` about the point `c`.
fn rotate_about(c: DVec3, r: DMat3) -> DAffine3 {
    DAffine3::from_mat3_translation(r, c - r * c)
}

impl HandModel {
    pub fn new(template: TemplateMesh, rig: Rig) -> Result<Self> {
        template.validate("template")?;
        rig.validate(template.vertex_count(), "rig")?;
        let skin = rig.sparse_weights();
        Ok(Self {
            template,
            rig,
            skin,
        })
    }

    /// The generic hand shipped in weights/hand/ (embedded in the binary).
    pub fn generic() -> Result<Self> {
        let template =
            TemplateMesh::from_obj_str(Path::new("weights/hand/generic-hand.obj"), EMBEDDED_OBJ)?;
        let rig = Rig::from_bytes(EMBEDDED_RIG).map_err(|e| {
            Error::format("weights/hand/generic-hand-rig.safetensors", e.to_string())
        })?;
        Self::new(template, rig)
    }

    /// A template from files: an OBJ with texture coordinates and its rig.
    pub fn load(obj: &Path, rig: &Path) -> Result<Self> {
        let template = TemplateMesh::read_obj(obj)?;
        let rig_data = Rig::read(rig)?;
        rig_data
            .validate(template.vertex_count(), &rig.display().to_string())
            .map_err(|e| Error::format(rig, format!("does not fit {}: {e}", obj.display())))?;
        Self::new(template, rig_data)
    }

    /// A template directory holding [`TEMPLATE_OBJ`] and [`TEMPLATE_RIG`].
    pub fn load_dir(dir: &Path) -> Result<Self> {
        Self::load(&dir.join(TEMPLATE_OBJ), &dir.join(TEMPLATE_RIG))
    }

    pub fn vertex_count(&self) -> usize {
        self.template.vertex_count()
    }

    pub fn skin(&self) -> &[Vec<(usize, f64)>] {
        &self.skin
    }

    /// The shape maps `S_b` and shaped rest joint centres.
    pub fn shape_maps(&self, shape: &HandShape) -> Result<(Vec<DAffine3>, Vec<DVec3>)> {
        shape.check()?;
        let rig = &self.rig;
        let s = shape.scale as f64;
        let mut maps: Vec<DAffine3> = Vec::with_capacity(rig.joint_count());
        let mut joints: Vec<DVec3> = Vec::with_capacity(rig.joint_count());
        for k in 0..rig.joint_count() {
            let f = rig.bind_frames[k];
            let diag = match rig.joint_ray[k] {
                r @ 1..=5 => {
                    let r = r as usize - 1;
                    let t = shape.finger_thickness[r] as f64;
                    DVec3::new(t, t, shape.finger_length[r] as f64)
                }
                _ => DVec3::new(
                    shape.palm_width as f64,
                    shape.palm_thickness as f64,
                    shape.palm_length as f64,
                ),
            };
            let a = f * DMat3::from_diagonal(diag * s) * f.transpose();
            let j = rig.bind_positions[k];
            let jn = if k == 0 {
                j
            } else {
                maps[rig.parents[k] as usize].transform_point3(j)
            };
            maps.push(DAffine3::from_mat3_translation(a, jn - a * j));
            joints.push(jn);
        }
        Ok((maps, joints))
    }

    /// Shape, then forward kinematics: the skeleton of a posed hand (right-handed frame).
    pub fn skeleton(&self, pose: &HandPose, shape: &HandShape) -> Result<Skeleton> {
        let rig = &self.rig;
        if pose
            .global
            .iter()
            .chain(pose.dofs().iter())
            .any(|x| !x.is_finite())
        {
            return Err(Error::InvalidArgument("pose has a non-finite angle".into()));
        }
        let (shape_maps, rest_joints) = self.shape_maps(shape)?;
        let n = rig.joint_count();
        let mut local = vec![DMat3::IDENTITY; n];
        for (d, &angle) in rig.dofs.iter().zip(pose.dofs().iter()) {
            let axis = rig.bind_frames[d.joint] * d.axis;
            local[d.joint] *= DMat3::from_axis_angle(axis.normalize(), angle as f64);
        }
        let g = DVec3::new(
            pose.global[0] as f64,
            pose.global[1] as f64,
            pose.global[2] as f64,
        );
        let global = if g.length() > 0.0 {
            DMat3::from_quat(DQuat::from_scaled_axis(g))
        } else {
            DMat3::IDENTITY
        };
        let mut transforms: Vec<DAffine3> = Vec::with_capacity(n);
        for k in 0..n {
            let t = if k == 0 {
                rotate_about(rest_joints[0], global)
            } else {
                transforms[rig.parents[k] as usize] * rotate_about(rest_joints[k], local[k])
            };
            transforms.push(t);
        }
        let joints = (0..n)
            .map(|k| transforms[k].transform_point3(rest_joints[k]))
            .collect();
        let keypoints = rig
            .keypoint_rest
            .iter()
            .zip(&rig.keypoint_joint)
            .map(|(&p, &b)| transforms[b].transform_point3(shape_maps[b].transform_point3(p)))
            .collect();
        Ok(Skeleton {
            shape_maps,
            transforms,
            joints,
            keypoints,
        })
    }

    /// Shapes and poses `rest` points with skin `weights` (the template's or a finer mesh's).
    pub fn skin_points(
        skeleton: &Skeleton,
        rest: &[DVec3],
        weights: &[Vec<(usize, f64)>],
    ) -> Vec<DVec3> {
        rest.iter()
            .zip(weights)
            .map(|(&v, w)| {
                let shaped: DVec3 = w
                    .iter()
                    .map(|&(b, wb)| skeleton.shape_maps[b].transform_point3(v) * wb)
                    .sum();
                w.iter()
                    .map(|&(b, wb)| skeleton.transforms[b].transform_point3(shaped) * wb)
                    .sum()
            })
            .collect()
    }

    /// The posed, shaped hand of `side`.
    pub fn pose(&self, pose: &HandPose, shape: &HandShape, side: Side) -> Result<PosedHand> {
        let skel = self.skeleton(pose, shape)?;
        let rest: Vec<DVec3> = self.template.positions.iter().map(|&p| to_d(p)).collect();
        let verts = Self::skin_points(&skel, &rest, &self.skin);
        Ok(PosedHand {
            side,
            vertices: mirror_points(verts.iter().map(|&v| to_f32(v)).collect(), side),
            keypoints: mirror_points(skel.keypoints.iter().map(|&v| to_f32(v)).collect(), side),
            joints: mirror_points(skel.joints.iter().map(|&v| to_f32(v)).collect(), side),
        })
    }

    /// The 21 keypoints from vertices with the regressor: J = R · V.
    pub fn regress(&self, vertices: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        let v = self.vertex_count();
        if vertices.len() != v {
            return Err(Error::InvalidArgument(format!(
                "{} vertices given to the regressor of a {v}-vertex template",
                vertices.len()
            )));
        }
        Ok(regress_with(&self.rig.regressor, vertices))
    }

    /// The template's topology with `vertices`, wound for `side`.
    pub fn mesh(&self, vertices: Vec<[f32; 3]>, side: Side) -> Result<TemplateMesh> {
        let mut m = self.template.with_positions(vertices)?;
        if side == Side::Left {
            flip_winding(&mut m);
        }
        Ok(m)
    }
}

/// J = R · V with a dense [21, V] regressor.
pub fn regress_with(regressor: &[f32], vertices: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let v = vertices.len();
    if v == 0 {
        return vec![[0.0; 3]; regressor.len().min(21)];
    }
    regressor
        .chunks_exact(v)
        .map(|row| {
            let mut acc = [0.0f64; 3];
            for (w, p) in row.iter().zip(vertices) {
                if *w != 0.0 {
                    for c in 0..3 {
                        acc[c] += *w as f64 * p[c] as f64;
                    }
                }
            }
            [acc[0] as f32, acc[1] as f32, acc[2] as f32]
        })
        .collect()
}

/// x → −x for a left hand.
pub fn mirror_points(mut points: Vec<[f32; 3]>, side: Side) -> Vec<[f32; 3]> {
    if side == Side::Left {
        for p in &mut points {
            p[0] = -p[0];
        }
    }
    points
}

/// Reverses every triangle's winding (after mirroring, so normals point outward again).
pub fn flip_winding(mesh: &mut TemplateMesh) {
    for (f, t) in mesh.faces.iter_mut().zip(mesh.face_uvs.iter_mut()) {
        f.swap(1, 2);
        t.swap(1, 2);
    }
}
