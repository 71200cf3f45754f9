//! The fine topology for super-resolution and its pose-aware surface detail.
//!
//! Topology: every triangle is split into four by its edge midpoints. The fine mesh keeps the
//! coarse vertices first (same indices), then one vertex per coarse edge (in order of first use);
//! texture coordinates likewise, with one midpoint per texture-coordinate edge, so a seam edge
//! gets a midpoint on each side. Triangle (a, b, c) with midpoints (ab, bc, ca) becomes
//! (a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca). Skin weights of a midpoint are the mean of
//! its ends', so the fine hand poses with the same skeleton.
//!
//! Detail: a displacement along the posed surface normal, a fixed function of each vertex's rest
//! position and of the pose, in the range 0.3–1.5 mm:
//! - volar flexion creases at the MCP (digito-palmar), PIP and DIP of each finger and the thumb's
//!   MCP and IP: 0.3 mm deep when straight, 1.5 mm at full flexion;
//! - dorsal knuckle wrinkles over each PIP: 0.7 mm when straight, smoothing to 0.3 mm as the skin
//!   stretches in flexion;
//! - nail plates on each distal phalanx: raised 0.5 mm, with a 0.4 mm groove at the nail fold;
//! - three palm lines (heart, head, life): 0.4 mm, deepening to 1.2 mm as the fingers close.
//!
//! The coarse mesh (vertices ~6.7 mm apart) cannot express these; the fine one (~3.4 mm) can in
//! part, and its UV map at S = 256 (~1.3 mm per texel) can carry them.

use std::collections::HashMap;

use glam::DVec3;

use crate::error::Result;
use crate::hand::obj::TemplateMesh;
use crate::hand::pose::{HandPose, HandShape};
use crate::hand::rig::DOF_NAMES;
use crate::hand::skinning::{flip_winding, mirror_points, to_d, HandModel, Side};

/// How a detail feature's depth follows the pose.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Drive {
    /// Flexion of one degree of freedom, normalised to [0, 1] by its upper limit.
    Flex(usize),
    /// 1 − that.
    Extend(usize),
    /// Mean MCP flexion of the four fingers.
    Grip,
    /// Always 1.
    Fixed,
}

#[derive(Clone, Copy, Debug)]
struct Feature {
    drive: Drive,
    /// Displacement (metres, + outward) at activation 0 and 1.
    at0: f64,
    at1: f64,
}

/// The fine topology of a template and the detail attached to it.
#[derive(Clone, Debug)]
pub struct FineHand {
    pub mesh: TemplateMesh,
    /// For every fine vertex past the coarse ones: the two coarse vertices it is the midpoint of.
    pub midpoints: Vec<[u32; 2]>,
    weights: Vec<Vec<(usize, f64)>>,
    features: Vec<Feature>,
    /// Per fine vertex: (feature, profile weight in [0, 1]).
    detail: Vec<Vec<(usize, f64)>>,
    limits_hi: Vec<f64>,
    coarse_vertices: usize,
}

/// Splits every triangle of `mesh` into four; returns the fine mesh and each new vertex's ends.
pub fn subdivide(mesh: &TemplateMesh) -> (TemplateMesh, Vec<[u32; 2]>) {
    let mut positions = mesh.positions.clone();
    let mut uvs = mesh.uvs.clone();
    let mut vmid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut tmid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut ends = Vec::new();
    let mut faces = Vec::with_capacity(4 * mesh.faces.len());
    let mut face_uvs = Vec::with_capacity(4 * mesh.faces.len());
    for (f, t) in mesh.faces.iter().zip(&mesh.face_uvs) {
        let mut mv = [0u32; 3];
        let mut mt = [0u32; 3];
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            let key = (a.min(b), a.max(b));
            mv[e] = *vmid.entry(key).or_insert_with(|| {
                let (p, q) = (mesh.positions[a as usize], mesh.positions[b as usize]);
                positions.push([
                    0.5 * (p[0] + q[0]),
                    0.5 * (p[1] + q[1]),
                    0.5 * (p[2] + q[2]),
                ]);
                ends.push([key.0, key.1]);
                positions.len() as u32 - 1
            });
            let (a, b) = (t[e], t[(e + 1) % 3]);
            let key = (a.min(b), a.max(b));
            mt[e] = *tmid.entry(key).or_insert_with(|| {
                let (p, q) = (mesh.uvs[a as usize], mesh.uvs[b as usize]);
                uvs.push([0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])]);
                uvs.len() as u32 - 1
            });
        }
        let [ab, bc, ca] = mv;
        faces.extend([[f[0], ab, ca], [ab, f[1], bc], [ca, bc, f[2]], [ab, bc, ca]]);
        let [tab, tbc, tca] = mt;
        face_uvs.extend([
            [t[0], tab, tca],
            [tab, t[1], tbc],
            [tca, tbc, t[2]],
            [tab, tbc, tca],
        ]);
    }
    (
        TemplateMesh {
            positions,
            uvs,
            faces,
            face_uvs,
        },
        ends,
    )
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn gauss(x: f64, sigma: f64) -> f64 {
    (-0.5 * (x / sigma).powi(2)).exp()
}

fn dof(name: &str) -> usize {
    DOF_NAMES.iter().position(|n| *n == name).unwrap_or(0)
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

impl FineHand {
    /// The fine topology and detail of `model` (the rig must follow the WebXR joint layout of
    /// [`crate::hand::importer::WEBXR_JOINTS`] for the detail; other rigs get no detail).
    pub fn new(model: &HandModel) -> Result<Self> {
        let (mesh, midpoints) = subdivide(&model.template);
        mesh.validate("fine template")?;
        let coarse = model.template.vertex_count();
        let skin = model.skin();
        let mut weights: Vec<Vec<(usize, f64)>> = skin.to_vec();
        for &[a, b] in &midpoints {
            let mut w: Vec<(usize, f64)> = Vec::new();
            for &(j, x) in skin[a as usize].iter().chain(&skin[b as usize]) {
                match w.iter_mut().find(|e| e.0 == j) {
                    Some(e) => e.1 += 0.5 * x,
                    None => w.push((j, 0.5 * x)),
                }
            }
            weights.push(w);
        }
        let mut fine = Self {
            mesh,
            midpoints,
            weights,
            features: Vec::new(),
            detail: Vec::new(),
            limits_hi: model.rig.dofs.iter().map(|d| d.limits[1]).collect(),
            coarse_vertices: coarse,
        };
        fine.detail = vec![Vec::new(); fine.mesh.vertex_count()];
        if model.rig.joint_count() == 25 {
            fine.build_detail(model);
        }
        Ok(fine)
    }

    pub fn vertex_count(&self) -> usize {
        self.mesh.vertex_count()
    }

    /// The fine mesh's regressor: the coarse one, zero on the new vertices.
    pub fn regressor(&self, model: &HandModel) -> Vec<f32> {
        let (vc, vf) = (self.coarse_vertices, self.vertex_count());
        let mut out = vec![0.0f32; 21 * vf];
        for k in 0..21 {
            out[k * vf..k * vf + vc].copy_from_slice(&model.rig.regressor[k * vc..(k + 1) * vc]);
        }
        out
    }

    fn add(&mut self, drive: Drive, at0: f64, at1: f64, profile: impl Fn(usize, DVec3) -> f64) {
        let id = self.features.len();
        self.features.push(Feature { drive, at0, at1 });
        for v in 0..self.mesh.vertex_count() {
            let w = profile(v, to_d(self.mesh.positions[v]));
            if w > 1e-3 {
                self.detail[v].push((id, w.min(1.0)));
            }
        }
    }

    /// Skin weight of vertex `v` on `joints`.
    fn weight_on(&self, v: usize, joints: &[usize]) -> f64 {
        self.weights[v]
            .iter()
            .filter(|(j, _)| joints.contains(j))
            .map(|(_, w)| w)
            .sum()
    }

    fn build_detail(&mut self, model: &HandModel) {
        let rig = &model.rig;
        let jp = &rig.bind_positions;
        let fr = &rig.bind_frames;
        let mm = 1e-3;
        // Finger rays: (first joint of the ray, dof prefix, is thumb).
        let rays: [(usize, &str); 5] = [
            (1, "thumb"),
            (6, "index"),
            (11, "middle"),
            (16, "ring"),
            (21, "little"),
        ];
        for (r, (first, name)) in rays.iter().enumerate() {
            let thumb = r == 0;
            // Joints with a flexion crease: (joint, dof, offset along the bone in metres).
            let mut creases: Vec<(usize, usize, f64)> = Vec::new();
            if thumb {
                creases.push((2, dof("thumb_mcp_flex"), 0.0));
                creases.push((3, dof("thumb_ip_flex"), 0.0));
            } else {
                let prox_len = (jp[first + 1] - jp[*first]).length();
                creases.push((*first, dof(&format!("{name}_mcp_flex")), 0.3 * prox_len));
                creases.push((first + 1, dof(&format!("{name}_pip_flex")), 0.0));
                creases.push((first + 2, dof(&format!("{name}_dip_flex")), 0.0));
            }
            for (j, d, s0) in creases {
                let (parent, child) = (rig.parents[j] as usize, j);
                let axis = (jp[j + 1] - jp[j]).normalize();
                let volar = -fr[j].y_axis;
                let centre = jp[j];
                let bones = [parent, child];
                let sigma = 1.6 * mm;
                let this = &*self;
                let profiles: Vec<f64> = (0..this.mesh.vertex_count())
                    .map(|v| {
                        let x = to_d(this.mesh.positions[v]);
                        let rel = x - centre;
                        let s = rel.dot(axis);
                        let perp = rel - axis * s;
                        let cos = perp.normalize_or_zero().dot(volar);
                        gauss(s - s0, sigma)
                            * smoothstep(0.15, 0.6, cos)
                            * smoothstep(0.45, 0.8, this.weight_on(v, &bones))
                    })
                    .collect();
                self.add(Drive::Flex(d), -0.3 * mm, -1.5 * mm, |v, _| profiles[v]);
                // Dorsal wrinkles over the PIP (fingers) / IP (thumb).
                let dorsal_joint = if thumb { 3 } else { first + 1 };
                if j == dorsal_joint {
                    let this = &*self;
                    let profiles: Vec<f64> = (0..this.mesh.vertex_count())
                        .map(|v| {
                            let x = to_d(this.mesh.positions[v]);
                            let rel = x - centre;
                            let s = rel.dot(axis);
                            let perp = rel - axis * s;
                            let cos = perp.normalize_or_zero().dot(-volar);
                            gauss(s, 2.0 * mm)
                                * smoothstep(0.3, 0.75, cos)
                                * smoothstep(0.45, 0.8, this.weight_on(v, &bones))
                        })
                        .collect();
                    self.add(Drive::Extend(d), -0.7 * mm, -0.3 * mm, |v, _| profiles[v]);
                }
            }
            // Nail plate on the distal phalanx.
            let distal = if thumb { 3 } else { first + 2 };
            let tip = rig.keypoint_rest[4 * r + 4];
            let axis = (tip - jp[distal]).normalize();
            let len = (tip - jp[distal]).length();
            let lateral = fr[distal].x_axis;
            let dorsal = fr[distal].y_axis;
            let this = &*self;
            // Finger radius: median distance to the axis of the distal bone's vertices.
            let mut radii: Vec<f64> = (0..this.mesh.vertex_count())
                .filter(|&v| this.weight_on(v, &[distal]) > 0.9)
                .filter_map(|v| {
                    let rel = to_d(this.mesh.positions[v]) - jp[distal];
                    let s = rel.dot(axis);
                    (s > 0.2 * len && s < 0.7 * len).then(|| (rel - axis * s).length())
                })
                .collect();
            radii.sort_by(f64::total_cmp);
            let radius = radii.get(radii.len() / 2).copied().unwrap_or(6.0 * mm);
            let plate: Vec<(f64, f64)> = (0..this.mesh.vertex_count())
                .map(|v| {
                    let rel = to_d(this.mesh.positions[v]) - jp[distal];
                    let s = rel.dot(axis);
                    let l = rel.dot(lateral);
                    let h = rel.dot(dorsal);
                    let on_back = smoothstep(0.2 * radius, 0.5 * radius, h)
                        * smoothstep(0.5, 0.8, this.weight_on(v, &[distal]));
                    let across = 1.0 - smoothstep(0.45 * radius, 0.7 * radius, l.abs());
                    let along = smoothstep(0.2 * len, 0.35 * len, s)
                        * (1.0 - smoothstep(0.85 * len, 1.05 * len, s));
                    let fold = gauss(s - 0.2 * len, 1.0 * mm);
                    (on_back * across * along, on_back * across * fold)
                })
                .collect();
            self.add(Drive::Fixed, 0.5 * mm, 0.5 * mm, |v, _| plate[v].0);
            self.add(Drive::Fixed, -0.4 * mm, -0.4 * mm, |v, _| plate[v].1);
        }
        // Palm lines, in palm coordinates: a across (toward the little finger), b along (wrist
        // to knuckles).
        let w = jp[0];
        let across = fr[0].x_axis;
        let along = -fr[0].z_axis;
        let volar = -fr[0].y_axis;
        let pc = |x: DVec3| [(x - w).dot(across), (x - w).dot(along)];
        let (ai, al) = (pc(jp[6])[0], pc(jp[21])[0]);
        let bm = pc(jp[11])[1];
        let at = |t: f64, b: f64| [ai + t * (al - ai), b * bm];
        let lines: [Vec<[f64; 2]>; 3] = [
            vec![at(1.15, 0.78), at(0.6, 0.84), at(0.25, 0.9), at(0.05, 0.97)],
            vec![at(-0.1, 0.76), at(0.3, 0.68), at(0.7, 0.6), at(1.0, 0.56)],
            vec![
                at(-0.1, 0.74),
                at(-0.3, 0.55),
                at(-0.28, 0.35),
                at(-0.1, 0.15),
            ],
        ];
        let palm_bones = [0, 5, 10, 15, 20];
        for line in lines {
            let this = &*self;
            let profiles: Vec<f64> = (0..this.mesh.vertex_count())
                .map(|v| {
                    let x = to_d(this.mesh.positions[v]);
                    let p = pc(x);
                    let d = line
                        .windows(2)
                        .map(|s| segment_distance(p, s[0], s[1]))
                        .fold(f64::INFINITY, f64::min);
                    gauss(d, 1.6 * mm)
                        * smoothstep(2.0 * mm, 7.0 * mm, (x - w).dot(volar))
                        * smoothstep(0.5, 0.85, this.weight_on(v, &palm_bones))
                })
                .collect();
            self.add(Drive::Grip, -0.4 * mm, -1.2 * mm, |v, _| profiles[v]);
        }
    }

    fn activation(&self, drive: Drive, dofs: &[f32; 21]) -> f64 {
        let flex = |d: usize| (dofs[d] as f64 / self.limits_hi[d].max(1e-6)).clamp(0.0, 1.0);
        match drive {
            Drive::Flex(d) => flex(d),
            Drive::Extend(d) => 1.0 - flex(d),
            Drive::Grip => [5, 9, 13, 17].iter().map(|&d| flex(d)).sum::<f64>() / 4.0,
            Drive::Fixed => 1.0,
        }
    }

    /// Per fine vertex displacement along the normal (metres) for `pose`.
    pub fn detail_offsets(&self, pose: &HandPose) -> Vec<f64> {
        let dofs = pose.dofs();
        let depth: Vec<f64> = self
            .features
            .iter()
            .map(|f| {
                let a = self.activation(f.drive, &dofs);
                f.at0 + (f.at1 - f.at0) * a
            })
            .collect();
        self.detail
            .iter()
            .map(|list| {
                // Overlapping features: the deepest crease wins, raised parts add.
                let mut down = 0.0f64;
                let mut up = 0.0f64;
                for &(f, w) in list {
                    let x = depth[f] * w;
                    if x < 0.0 {
                        down = down.min(x);
                    } else {
                        up += x;
                    }
                }
                down + up
            })
            .collect()
    }

    /// The fine posed hand, without detail (`with_detail = false`) or with it.
    pub fn pose(
        &self,
        model: &HandModel,
        pose: &HandPose,
        shape: &HandShape,
        side: Side,
        with_detail: bool,
    ) -> Result<Vec<[f32; 3]>> {
        let skel = model.skeleton(pose, shape)?;
        let rest: Vec<DVec3> = self.mesh.positions.iter().map(|&p| to_d(p)).collect();
        let mut posed = HandModel::skin_points(&skel, &rest, &self.weights);
        if with_detail {
            let normals = vertex_normals(&posed, &self.mesh.faces);
            let offsets = self.detail_offsets(pose);
            // Detail scales with the hand's size.
            let s = shape.scale as f64;
            for ((p, n), o) in posed.iter_mut().zip(&normals).zip(&offsets) {
                *p += *n * (*o * s);
            }
        }
        Ok(mirror_points(
            posed
                .iter()
                .map(|v| [v.x as f32, v.y as f32, v.z as f32])
                .collect(),
            side,
        ))
    }

    /// The fine topology with `vertices`, wound for `side`.
    pub fn mesh_for(&self, vertices: Vec<[f32; 3]>, side: Side) -> Result<TemplateMesh> {
        let mut m = self.mesh.with_positions(vertices)?;
        if side == Side::Left {
            flip_winding(&mut m);
        }
        Ok(m)
    }
}

/// Area-weighted unit vertex normals.
pub fn vertex_normals(points: &[DVec3], faces: &[[u32; 3]]) -> Vec<DVec3> {
    let mut n = vec![DVec3::ZERO; points.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| points[i as usize]);
        let fn_ = (b - a).cross(c - a);
        for &i in f {
            n[i as usize] += fn_;
        }
    }
    n.into_iter().map(|x| x.normalize_or_zero()).collect()
}
