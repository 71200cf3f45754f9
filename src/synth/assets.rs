//! What the generator derives once per template: the fine hand, per-vertex skin attributes, the
//! forearm's frame, tube topology and the occluders' unit meshes.

use std::f64::consts::TAU;
use std::ops::Range;

use glam::DVec3;

use crate::error::{Error, Result};
use crate::hand::fine::vertex_normals;
use crate::hand::{FineHand, HandModel, HandPose, HandShape, Side};

/// One vertex as the render pipelines read it (48 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Vertex {
    /// Camera frame (hand, forearm, sleeve) or object frame (occluders), metres.
    pub pos: [f32; 3],
    pub normal: [f32; 3],
    /// Rest / object-space position: drives surface patterns and skin mottling.
    pub local: [f32; 3],
    /// Skin: (palm side 0..1, nail 0..1, crease depth 0..1, mottling −0.5..0.5). Objects: zero.
    pub attr: [f32; 4],
}

/// The occluder primitives, in the order of [`Assets::occluder_ranges`].
pub const OCCLUDER_KINDS: [&str; 4] = ["sphere", "box", "cylinder", "torus"];

/// Rings and segments of the forearm / sleeve tube.
pub const TUBE_RINGS: usize = 9;
pub const TUBE_SEGMENTS: usize = 20;
/// Vertices of one tube: rings plus the centre of the far cap.
pub const TUBE_VERTICES: usize = TUBE_RINGS * TUBE_SEGMENTS + 1;

/// Where the forearm leaves the hand, in the template's rest frame (right hand).
#[derive(Clone, Copy, Debug)]
pub struct ArmFrame {
    pub wrist: DVec3,
    /// From the knuckles toward the elbow.
    pub axis: DVec3,
    /// Across the wrist (toward the index side).
    pub across: DVec3,
    /// Palm-to-back direction.
    pub normal: DVec3,
    /// Section centre relative to the wrist joint, along `across` and `normal`.
    pub centre: [f64; 2],
    /// Semi-axes along `across` and `normal` (metres).
    pub radii: [f64; 2],
    /// Farthest extent of the hand along `axis` from the wrist joint (the cut).
    pub cut: f64,
}

/// Per-template data of the generator.
pub struct Assets {
    pub model: HandModel,
    pub fine: FineHand,
    /// Fine vertex → 0 (back of the hand) … 1 (palm, volar side of the fingers).
    pub palmness: Vec<f32>,
    /// Fine vertex → skin mottling in −0.5 … 0.5 ([`mottle`] of its rest position).
    pub mottle: Vec<f32>,
    pub arm: ArmFrame,
    /// Static index buffer: fine faces (right, left winding), tube (right, left), occluders.
    pub indices: Vec<u32>,
    pub fine_right: Range<u32>,
    pub fine_left: Range<u32>,
    pub tube_right: Range<u32>,
    pub tube_left: Range<u32>,
    /// Occluder unit meshes, all in one vertex array.
    pub occluder_vertices: Vec<Vertex>,
    /// Index range and base vertex of each of [`OCCLUDER_KINDS`].
    pub occluder_ranges: Vec<(Range<u32>, i32)>,
}

fn lattice(i: [i64; 3]) -> f64 {
    let mut h = (i[0] as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (i[1] as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
        ^ (i[2] as u64).wrapping_mul(0x1656_67b1_9e37_79f9);
    h = crate::synth::mix64(h);
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1] on a lattice of `cell` metres.
fn value_noise(p: [f32; 3], cell: f64) -> f64 {
    let x = p.map(|c| c as f64 / cell);
    let i = x.map(|c| c.floor() as i64);
    let f: Vec<f64> = (0..3)
        .map(|k| {
            let t = x[k] - i[k] as f64;
            t * t * (3.0 - 2.0 * t)
        })
        .collect();
    let mut acc = 0.0;
    for corner in 0..8 {
        let o = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
        let mut w = 1.0;
        for k in 0..3 {
            w *= if o[k] == 1 { f[k] } else { 1.0 - f[k] };
        }
        acc += w * lattice([i[0] + o[0] as i64, i[1] + o[1] as i64, i[2] + o[2] as i64]);
    }
    acc
}

/// Skin mottling at a rest position: two octaves of value noise (11 mm and 4 mm), −0.5 … 0.5.
pub fn mottle(p: [f32; 3]) -> f32 {
    (0.65 * value_noise(p, 0.011) + 0.35 * value_noise(p, 0.004) - 0.5) as f32
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn d3(p: [f32; 3]) -> DVec3 {
    DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

pub(crate) fn f3(p: DVec3) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

impl Assets {
    pub fn new(model: HandModel) -> Result<Self> {
        let fine = FineHand::new(&model)?;
        // Palm side: rest normals against the volar direction of the wrist frame (as the fine
        // hand's palm lines use it).
        let volar = -model.rig.bind_frames[0].y_axis;
        let rest: Vec<DVec3> = fine.mesh.positions.iter().map(|&p| d3(p)).collect();
        let normals = vertex_normals(&rest, &fine.mesh.faces);
        let palmness = normals
            .iter()
            .map(|n| smoothstep(-0.1, 0.6, n.dot(volar)) as f32)
            .collect();
        let mottle = fine.mesh.positions.iter().map(|&p| mottle(p)).collect();
        let arm = arm_frame(&model)?;

        let mut indices: Vec<u32> = Vec::new();
        let push = |tris: &[[u32; 3]], flip: bool, out: &mut Vec<u32>| -> Range<u32> {
            let start = out.len() as u32;
            for t in tris {
                if flip {
                    out.extend_from_slice(&[t[0], t[2], t[1]]);
                } else {
                    out.extend_from_slice(t);
                }
            }
            start..out.len() as u32
        };
        let fine_right = push(&fine.mesh.faces, false, &mut indices);
        let fine_left = push(&fine.mesh.faces, true, &mut indices);
        let tube = tube_triangles();
        let tube_right = push(&tube, false, &mut indices);
        let tube_left = push(&tube, true, &mut indices);
        let mut occluder_vertices = Vec::new();
        let mut occluder_ranges = Vec::new();
        for kind in 0..OCCLUDER_KINDS.len() {
            let (verts, tris) = occluder_mesh(kind);
            let base = occluder_vertices.len() as i32;
            occluder_vertices.extend(verts);
            occluder_ranges.push((push(&tris, false, &mut indices), base));
        }
        Ok(Self {
            model,
            fine,
            palmness,
            mottle,
            arm,
            indices,
            fine_right,
            fine_left,
            tube_right,
            tube_left,
            occluder_vertices,
            occluder_ranges,
        })
    }

    pub fn generic() -> Result<Self> {
        Self::new(HandModel::generic()?)
    }

    pub fn fine_range(&self, side: Side) -> Range<u32> {
        match side {
            Side::Right => self.fine_right.clone(),
            Side::Left => self.fine_left.clone(),
        }
    }

    pub fn tube_range(&self, side: Side) -> Range<u32> {
        match side {
            Side::Right => self.tube_right.clone(),
            Side::Left => self.tube_left.clone(),
        }
    }
}

/// The forearm's frame from the rest hand: the axis from the middle knuckle through the wrist,
/// the section of the hand just before its cut.
fn arm_frame(model: &HandModel) -> Result<ArmFrame> {
    let rest = model.pose(&HandPose::default(), &HandShape::default(), Side::Right)?;
    let kp = |i: usize| d3(rest.keypoints[i]);
    let wrist = kp(0);
    let axis = (wrist - kp(9)).normalize();
    let spread = kp(5) - kp(17);
    let across = (spread - axis * spread.dot(axis)).normalize();
    let normal = axis.cross(across);
    let ts: Vec<f64> = rest
        .vertices
        .iter()
        .map(|&v| (d3(v) - wrist).dot(axis))
        .collect();
    let cut = ts.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut n = 0;
    for (v, &t) in rest.vertices.iter().zip(&ts) {
        if t > cut - 0.02 && t < cut - 0.006 {
            let r = d3(*v) - wrist;
            let q = [r.dot(across), r.dot(normal)];
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
            n += 1;
        }
    }
    if n < 6 || !cut.is_finite() {
        return Err(Error::InvalidArgument(
            "template: cannot find the wrist section for the forearm".into(),
        ));
    }
    Ok(ArmFrame {
        wrist,
        axis,
        across,
        normal,
        centre: [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])],
        radii: [0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])],
        cut,
    })
}

impl ArmFrame {
    /// Rest-frame points of a tube from `t0` to `t1` (distances along the axis from the wrist
    /// joint), its section the wrist's scaled by `radius(t)`, in [`tube_triangles`]' order.
    pub fn tube(&self, t0: f64, t1: f64, radius: impl Fn(f64) -> f64) -> Vec<DVec3> {
        let mut out = Vec::with_capacity(TUBE_VERTICES);
        for r in 0..TUBE_RINGS {
            let s = r as f64 / (TUBE_RINGS - 1) as f64;
            // Denser rings near the wrist, where the section changes.
            let t = t0 + (t1 - t0) * s * s;
            let k = radius(t);
            for g in 0..TUBE_SEGMENTS {
                let phi = TAU * g as f64 / TUBE_SEGMENTS as f64;
                let a = self.centre[0] + k * self.radii[0] * phi.cos();
                let b = self.centre[1] + k * self.radii[1] * phi.sin();
                out.push(self.wrist + self.axis * t + self.across * a + self.normal * b);
            }
        }
        let c = self.wrist
            + self.axis * t1
            + self.across * self.centre[0]
            + self.normal * self.centre[1];
        out.push(c);
        out
    }
}

/// Triangles of a tube (outward, counter-clockwise seen from outside for a right-handed frame):
/// quads between rings and a fan closing the far end.
pub fn tube_triangles() -> Vec<[u32; 3]> {
    let mut tris = Vec::new();
    let idx = |r: usize, g: usize| (r * TUBE_SEGMENTS + g % TUBE_SEGMENTS) as u32;
    for r in 0..TUBE_RINGS - 1 {
        for g in 0..TUBE_SEGMENTS {
            let (a, b, c, d) = (idx(r, g), idx(r, g + 1), idx(r + 1, g), idx(r + 1, g + 1));
            tris.push([a, b, c]);
            tris.push([b, d, c]);
        }
    }
    let centre = (TUBE_RINGS * TUBE_SEGMENTS) as u32;
    let last = TUBE_RINGS - 1;
    for g in 0..TUBE_SEGMENTS {
        tris.push([idx(last, g), idx(last, g + 1), centre]);
    }
    tris
}

/// Area-weighted vertex normals of `points` with `tris` (single precision).
pub fn normals_of(points: &[[f32; 3]], tris: impl Iterator<Item = [u32; 3]>) -> Vec<[f32; 3]> {
    let mut n = vec![[0.0f32; 3]; points.len()];
    for t in tris {
        let [a, b, c] = t.map(|i| points[i as usize]);
        let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let f = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        for &i in &t {
            for k in 0..3 {
                n[i as usize][k] += f[k];
            }
        }
    }
    for v in &mut n {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if l > 0.0 {
            for x in v.iter_mut() {
                *x /= l;
            }
        }
    }
    n
}

fn vtx(p: DVec3, n: DVec3) -> Vertex {
    Vertex {
        pos: f3(p),
        normal: f3(n),
        local: f3(p),
        attr: [0.0; 4],
    }
}

/// Unit meshes (about [-1, 1]³) of the occluder primitives, counter-clockwise from outside.
fn occluder_mesh(kind: usize) -> (Vec<Vertex>, Vec<[u32; 3]>) {
    let mut v = Vec::new();
    let mut t = Vec::new();
    match kind {
        0 => {
            // UV sphere.
            let (rings, segs) = (14, 24);
            for r in 0..=rings {
                let th = std::f64::consts::PI * r as f64 / rings as f64;
                for s in 0..=segs {
                    let ph = TAU * s as f64 / segs as f64;
                    let p = DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                    v.push(vtx(p, p));
                }
            }
            let row = segs + 1;
            for r in 0..rings {
                for s in 0..segs {
                    let a = (r * row + s) as u32;
                    let b = a + 1;
                    let c = a + row as u32;
                    let d = c + 1;
                    t.push([a, c, b]);
                    t.push([b, c, d]);
                }
            }
        }
        1 => {
            // Cube with flat faces.
            let axes = [DVec3::X, DVec3::Y, DVec3::Z];
            for (i, &n) in axes.iter().enumerate() {
                for sign in [1.0, -1.0] {
                    let n = n * sign;
                    let u = axes[(i + 1) % 3];
                    let w = n.cross(u);
                    let base = v.len() as u32;
                    for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                        v.push(vtx(n + u * a + w * b, n));
                    }
                    t.push([base, base + 1, base + 2]);
                    t.push([base, base + 2, base + 3]);
                }
            }
        }
        2 => {
            // Cylinder along z with flat caps.
            let segs = 24;
            for s in 0..=segs {
                let ph = TAU * s as f64 / segs as f64;
                let n = DVec3::new(ph.cos(), ph.sin(), 0.0);
                v.push(vtx(n - DVec3::Z, n));
                v.push(vtx(n + DVec3::Z, n));
            }
            for s in 0..segs as u32 {
                let (a, b, c, d) = (2 * s, 2 * s + 1, 2 * s + 2, 2 * s + 3);
                t.push([a, c, b]);
                t.push([b, c, d]);
            }
            for z in [-1.0f64, 1.0] {
                let n = DVec3::Z * z;
                let centre = v.len() as u32;
                v.push(vtx(n, n));
                for s in 0..=segs {
                    let ph = TAU * s as f64 / segs as f64;
                    v.push(vtx(DVec3::new(ph.cos(), ph.sin(), z), n));
                }
                for s in 0..segs as u32 {
                    let (a, b) = (centre + 1 + s, centre + 2 + s);
                    if z > 0.0 {
                        t.push([centre, a, b]);
                    } else {
                        t.push([centre, b, a]);
                    }
                }
            }
        }
        _ => {
            // Torus about z: tube radius 0.35, ring radius 0.65 (outer radius 1).
            let (segs, sides) = (28, 12);
            let (big, small) = (0.65, 0.35);
            for s in 0..=segs {
                let ph = TAU * s as f64 / segs as f64;
                let dir = DVec3::new(ph.cos(), ph.sin(), 0.0);
                for k in 0..=sides {
                    let th = TAU * k as f64 / sides as f64;
                    let n = dir * th.cos() + DVec3::Z * th.sin();
                    v.push(vtx(dir * big + n * small, n));
                }
            }
            let row = sides + 1;
            for s in 0..segs {
                for k in 0..sides {
                    let a = (s * row + k) as u32;
                    let b = a + 1;
                    let c = a + row as u32;
                    let d = c + 1;
                    t.push([a, c, b]);
                    t.push([b, c, d]);
                }
            }
        }
    }
    (v, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every primitive is wound counter-clockwise seen from outside: face normals point away
    /// from the centre.
    #[test]
    fn occluder_meshes_face_outward() {
        for kind in 0..OCCLUDER_KINDS.len() {
            let (v, t) = occluder_mesh(kind);
            let mut outward = 0.0;
            for tri in &t {
                let [a, b, c] = tri.map(|i| d3(v[i as usize].pos));
                let n = (b - a).cross(c - a);
                let centre = (a + b + c) / 3.0;
                // For the torus, "outward" is away from the tube's centre line.
                let reference = if kind == 3 {
                    let d = DVec3::new(centre.x, centre.y, 0.0).normalize_or_zero() * 0.65;
                    centre - d
                } else {
                    centre
                };
                outward += n.dot(reference);
            }
            assert!(outward > 0.0, "{} is wound inward", OCCLUDER_KINDS[kind]);
        }
    }

    #[test]
    fn forearm_tube_faces_outward() {
        let assets = Assets::generic().unwrap();
        let arm = assets.arm;
        let pts = arm.tube(arm.cut - 0.01, arm.cut + 0.2, |_| 1.0);
        let centre_at = |p: DVec3| {
            let t = (p - arm.wrist).dot(arm.axis);
            arm.wrist + arm.axis * t + arm.across * arm.centre[0] + arm.normal * arm.centre[1]
        };
        for tri in tube_triangles() {
            let [a, b, c] = tri.map(|i| pts[i as usize]);
            let n = (b - a).cross(c - a);
            let m = (a + b + c) / 3.0;
            let out = if tri.contains(&((TUBE_RINGS * TUBE_SEGMENTS) as u32)) {
                arm.axis
            } else {
                m - centre_at(m)
            };
            assert!(n.dot(out) > 0.0, "tube triangle {tri:?} faces inward");
        }
        // The wrist section is a plausible size (semi-axes of 1.5–4 cm).
        for r in arm.radii {
            assert!((0.012..0.04).contains(&r), "{:?}", arm.radii);
        }
    }
}
