//! What the generator derives once per template: the fine hand, per-vertex skin attributes, the
//! forearm's frame, tube topology and the occluders' unit meshes.

use std::f64::consts::TAU;
use std::ops::Range;

use glam::{DMat3, DQuat, DVec3};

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
pub const TUBE_SEGMENTS: usize = 40;
/// Vertices of one tube: rings plus the centre of the far cap.
pub const TUBE_VERTICES: usize = TUBE_RINGS * TUBE_SEGMENTS + 1;

/// Where the forearm leaves the hand, in the template's rest frame (right hand).
#[derive(Clone, Debug)]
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
    /// Semi-axes of the section just before the cut, along `across` and `normal` (metres).
    pub radii: [f64; 2],
    /// Farthest extent of the hand along `axis` from the wrist joint.
    pub cut: f64,
    /// For each tube segment: the two fine rim vertices (the border of the wrist cap) it lies
    /// between, and the weight of the second.
    pub rim: Vec<(u32, u32, f64)>,
    /// The rim points of the rest hand, per tube segment.
    pub rim_rest: Vec<DVec3>,
    /// Where each tube segment of the forearm starts along the axis: at the widest section of
    /// the 2 cm before the rim (the template's end flares and rounds off; the forearm hides that).
    pub start: Vec<f64>,
    /// Where each segment starts on the hand's surface: a fine triangle and barycentrics, and
    /// the point on the rest hand. The forearm's first ring lies on the skin: no gap, no step.
    pub attach: Vec<([u32; 3], [f64; 3])>,
    pub attach_rest: Vec<DVec3>,
    /// The skin weights (joint, weight) there: the forearm takes the blend of those joints'
    /// shape maps, as the hand's skin does.
    pub attach_weights: Vec<Vec<(usize, f64)>>,
    /// Fine faces of the wrist cap.
    pub cap_faces: Vec<bool>,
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
    h = crate::cpu::mix64(h);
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

pub(crate) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

pub(crate) fn d3(p: [f32; 3]) -> DVec3 {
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
        let arm = arm_frame(&model, &fine)?;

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

/// The faces of `mesh`'s UV island that lies farthest along `axis` (the wrist cap).
fn cap_island(mesh: &crate::hand::TemplateMesh, wrist: DVec3, axis: DVec3) -> Vec<bool> {
    let mut parent: Vec<usize> = (0..mesh.uvs.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for f in &mesh.face_uvs {
        let a = find(&mut parent, f[0] as usize);
        for &t in &f[1..] {
            let b = find(&mut parent, t as usize);
            parent[b] = a;
        }
    }
    let roots: Vec<usize> = mesh
        .face_uvs
        .iter()
        .map(|f| find(&mut parent, f[0] as usize))
        .collect();
    let mut reach: std::collections::HashMap<usize, (f64, usize)> = Default::default();
    for (f, &r) in mesh.faces.iter().zip(&roots) {
        let e = reach.entry(r).or_insert((0.0, 0));
        for &v in f {
            e.0 += (d3(mesh.positions[v as usize]) - wrist).dot(axis);
            e.1 += 1;
        }
    }
    let cap = reach
        .iter()
        .max_by(|a, b| (a.1 .0 / a.1 .1 as f64).total_cmp(&(b.1 .0 / b.1 .1 as f64)))
        .map(|(&r, _)| r);
    roots.iter().map(|&r| Some(r) == cap).collect()
}

/// The forearm's frame from the rest hand: the axis from the middle knuckle through the wrist,
/// the section of the hand just before its cut, the rim of the wrist cap.
fn arm_frame(model: &HandModel, fine: &FineHand) -> Result<ArmFrame> {
    let rest = model.pose(&HandPose::default(), &HandShape::default(), Side::Right)?;
    let kp = |i: usize| d3(rest.keypoints[i]);
    let wrist = kp(0);
    let axis = (wrist - kp(9)).normalize();
    let spread = kp(5) - kp(17);
    let across = (spread - axis * spread.dot(axis)).normalize();
    let normal = axis.cross(across);
    let mesh = &fine.mesh;
    let cap_faces = cap_island(mesh, wrist, axis);
    let mut in_cap = vec![false; mesh.vertex_count()];
    let mut outside = vec![false; mesh.vertex_count()];
    for (f, &cap) in mesh.faces.iter().zip(&cap_faces) {
        for &v in f {
            if cap {
                in_cap[v as usize] = true;
            } else {
                outside[v as usize] = true;
            }
        }
    }
    let rim_vertices: Vec<u32> = (0..mesh.vertex_count())
        .filter(|&v| in_cap[v] && outside[v])
        .map(|v| v as u32)
        .collect();
    let cap_count = cap_faces.iter().filter(|&&c| c).count();
    if rim_vertices.len() < 6 || cap_count * 20 > mesh.faces.len() {
        return Err(Error::InvalidArgument(format!(
            "template: no wrist cap to attach the forearm to ({} cap faces, {} rim vertices)",
            cap_count,
            rim_vertices.len()
        )));
    }
    let ts: Vec<f64> = rest
        .vertices
        .iter()
        .map(|&v| (d3(v) - wrist).dot(axis))
        .collect();
    let cut = ts.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // The section just before the lowest point of the rim.
    let rim_low = rim_vertices
        .iter()
        .map(|&v| (d3(mesh.positions[v as usize]) - wrist).dot(axis))
        .fold(f64::INFINITY, f64::min);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for (v, &t) in rest.vertices.iter().zip(&ts) {
        if t > rim_low - 0.012 && t < rim_low {
            let r = d3(*v) - wrist;
            let q = [r.dot(across), r.dot(normal)];
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
    }
    if !(lo[0] < hi[0] && lo[1] < hi[1] && cut.is_finite()) {
        return Err(Error::InvalidArgument(
            "template: cannot find the wrist section for the forearm".into(),
        ));
    }
    let centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let radii = [0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])];
    // Rim vertices by angle about the section centre; each tube segment interpolates the two
    // around its own angle.
    let angle = |v: u32| {
        let r = d3(mesh.positions[v as usize]) - wrist;
        let a = (r.dot(normal) - centre[1]) / radii[1];
        let b = (r.dot(across) - centre[0]) / radii[0];
        a.atan2(b).rem_euclid(TAU)
    };
    let mut by_angle: Vec<(f64, u32)> = rim_vertices.iter().map(|&v| (angle(v), v)).collect();
    by_angle.sort_by(|a, b| a.0.total_cmp(&b.0));
    let rim: Vec<(u32, u32, f64)> = (0..TUBE_SEGMENTS)
        .map(|g| {
            let phi = TAU * g as f64 / TUBE_SEGMENTS as f64;
            let n = by_angle.len();
            let next = by_angle.iter().position(|&(a, _)| a > phi).unwrap_or(0);
            let prev = (next + n - 1) % n;
            let (a0, v0) = by_angle[prev];
            let (mut a1, v1) = by_angle[next];
            let mut x = phi;
            if a1 <= a0 {
                a1 += TAU;
                if x < a0 {
                    x += TAU;
                }
            }
            let w = ((x - a0) / (a1 - a0).max(1e-9)).clamp(0.0, 1.0);
            (v0, v1, w)
        })
        .collect();
    let rim_rest: Vec<DVec3> = rim
        .iter()
        .map(|&(a, b, w)| {
            d3(mesh.positions[a as usize]) * (1.0 - w) + d3(mesh.positions[b as usize]) * w
        })
        .collect();
    // Per segment, the ray from the axis outward (in the plane across it) meets the wrist's
    // skin, from inside, at its first hit; over the 2 cm before the rim the forearm starts about
    // where that skin is farthest out (a plane fitted through those places): the template's end
    // flares a little and rounds off, and a forearm starting at the widest section covers both.
    let dirs: Vec<DVec3> = (0..TUBE_SEGMENTS)
        .map(|g| {
            let phi = TAU * g as f64 / TUBE_SEGMENTS as f64;
            (across * (radii[0] * phi.cos()) + normal * (radii[1] * phi.sin())).normalize()
        })
        .collect();
    let skin_at = |g: usize, t0: f64| -> Option<(f64, [u32; 3], [f64; 3], DVec3)> {
        let origin = wrist + axis * t0 + across * centre[0] + normal * centre[1];
        let mut first: Option<(f64, [u32; 3], [f64; 3])> = None;
        for f in &mesh.faces {
            let [a, b, c] = f.map(|i| d3(mesh.positions[i as usize]));
            if let Some((dist, u, v)) = ray_triangle(origin, dirs[g], a, b, c) {
                if first.is_none_or(|x| dist < x.0) {
                    first = Some((dist, *f, [1.0 - u - v, u, v]));
                }
            }
        }
        first.map(|(d, f, b)| (d, f, b, origin + dirs[g] * d))
    };
    let mut widest_t = Vec::with_capacity(TUBE_SEGMENTS);
    for (g, rim_point) in rim_rest.iter().enumerate() {
        let rim_t = (*rim_point - wrist).dot(axis);
        let best = (0..=10)
            .map(|j| rim_t - 0.02 + 0.002 * j as f64)
            .filter_map(|t0| skin_at(g, t0).map(|hit| (hit.0, t0)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(rim_t - 0.008, |(_, t0)| t0);
        widest_t.push(best);
    }
    // A start ring in one (tilted) plane: t0(φ) = a + b·cos φ + c·sin φ, least squares.
    let (mut m, mut y) = (DMat3::ZERO, DVec3::ZERO);
    for (g, &t) in widest_t.iter().enumerate() {
        let phi = TAU * g as f64 / TUBE_SEGMENTS as f64;
        let row = DVec3::new(1.0, phi.cos(), phi.sin());
        m += DMat3::from_cols(row * row.x, row * row.y, row * row.z);
        y += row * t;
    }
    let coef = m.inverse() * y;
    let mut start = Vec::with_capacity(TUBE_SEGMENTS);
    let mut attach = Vec::with_capacity(TUBE_SEGMENTS);
    let mut attach_rest = Vec::with_capacity(TUBE_SEGMENTS);
    for g in 0..TUBE_SEGMENTS {
        let phi = TAU * g as f64 / TUBE_SEGMENTS as f64;
        let t0 = coef.x + coef.y * phi.cos() + coef.z * phi.sin();
        let (_, face, bary, point) = skin_at(g, t0).ok_or_else(|| {
            Error::InvalidArgument("template: the forearm's start ring misses the hand".into())
        })?;
        start.push(t0);
        attach.push((face, bary));
        attach_rest.push(point);
    }
    // Skin weights of fine vertices: a coarse vertex's own, a midpoint's the mean of its ends'.
    let coarse = model.vertex_count();
    let weight_of = |v: usize| -> Vec<(usize, f64)> {
        if v < coarse {
            model.skin()[v].clone()
        } else {
            let [a, b] = fine.midpoints[v - coarse];
            let mut w: Vec<(usize, f64)> = Vec::new();
            for &(j, x) in model.skin()[a as usize]
                .iter()
                .chain(&model.skin()[b as usize])
            {
                match w.iter_mut().find(|e| e.0 == j) {
                    Some(e) => e.1 += 0.5 * x,
                    None => w.push((j, 0.5 * x)),
                }
            }
            w
        }
    };
    let attach_weights = attach
        .iter()
        .map(|(f, b)| {
            let mut w: Vec<(usize, f64)> = Vec::new();
            for k in 0..3 {
                for (j, x) in weight_of(f[k] as usize) {
                    match w.iter_mut().find(|e| e.0 == j) {
                        Some(e) => e.1 += b[k] * x,
                        None => w.push((j, b[k] * x)),
                    }
                }
            }
            w
        })
        .collect();
    Ok(ArmFrame {
        wrist,
        axis,
        across,
        normal,
        centre,
        radii,
        cut,
        rim,
        rim_rest,
        start,
        attach,
        attach_rest,
        attach_weights,
        cap_faces,
    })
}

impl ArmFrame {
    fn axis_point(&self, t: f64) -> DVec3 {
        self.wrist + self.axis * t + self.across * self.centre[0] + self.normal * self.centre[1]
    }

    /// Rest position of tube segment `g` at distance `t` along the axis: the hand's surface at
    /// the segment's start carried along the axis, widening toward the elbow, scaled by `k`
    /// about the axis.
    pub fn ring_point(&self, g: usize, t: f64, k: f64) -> DVec3 {
        let t0 = self.start[g];
        let start = self.attach_rest[g];
        // 6 % over the first 4 mm covers what is left of the flare between the fitted start
        // ring and the widest section (under 1 mm); 20 % more toward the elbow.
        let widen = (1.0 + 0.06 * smoothstep(t0, t0 + 0.004, t))
            * (1.0 + 0.2 * smoothstep(self.cut + 0.02, self.cut + 0.2, t));
        let c = self.axis_point(t);
        let p = start + self.axis * (t - t0);
        c + (p - c) * (k * widen)
    }

    /// Rest points of a tube in [`tube_triangles`]' order, from `start` (`None`: the forearm,
    /// starting on the hand's skin) to `end` along the axis, scaled by `k`, bent at the wrist by
    /// `bend` (a scaled rotation axis, applied fully from 5 cm past the cut on).
    pub fn tube(&self, start: Option<f64>, end: f64, k: f64, bend: DVec3) -> Vec<DVec3> {
        let mut out = Vec::with_capacity(TUBE_VERTICES);
        let bent = |p: DVec3, t: f64| {
            let b = DMat3::from_quat(DQuat::from_scaled_axis(
                bend * smoothstep(self.cut, self.cut + 0.05, t),
            ));
            self.wrist + b * (p - self.wrist)
        };
        for r in 0..TUBE_RINGS {
            // Denser rings near the wrist, where the section changes.
            let s = r as f64 / (TUBE_RINGS - 1) as f64;
            for g in 0..TUBE_SEGMENTS {
                let t0 = start.unwrap_or(self.start[g]);
                let t = t0 + (end - t0) * s * s;
                out.push(bent(self.ring_point(g, t, k), t));
            }
        }
        out.push(bent(self.axis_point(end), end));
        out
    }
}

/// Möller–Trumbore: the distance along `dir` and the barycentrics (u, v) of the hit, if any.
fn ray_triangle(
    origin: DVec3,
    dir: DVec3,
    a: DVec3,
    b: DVec3,
    c: DVec3,
) -> Option<(f64, f64, f64)> {
    let (e1, e2) = (b - a, c - a);
    let p = dir.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-15 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - a;
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = dir.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv;
    (t > 0.0).then_some((t, u, v))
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
        for (kind, name) in OCCLUDER_KINDS.iter().enumerate() {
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
            assert!(outward > 0.0, "{name} is wound inward");
        }
    }

    #[test]
    fn forearm_tube_faces_outward() {
        let assets = Assets::generic().unwrap();
        let arm = &assets.arm;
        let end = arm.cut + 0.25;
        for start in [None, Some(arm.cut + 0.05)] {
            let pts = arm.tube(start, end, 1.3, DVec3::ZERO);
            assert!(pts.iter().all(|p| p.is_finite()));
            for tri in tube_triangles() {
                let [a, b, c] = tri.map(|i| pts[i as usize]);
                let n = (b - a).cross(c - a);
                let m = (a + b + c) / 3.0;
                let out = if tri.contains(&((TUBE_RINGS * TUBE_SEGMENTS) as u32)) {
                    arm.axis
                } else {
                    m - arm.axis_point((m - arm.wrist).dot(arm.axis))
                };
                assert!(n.dot(out) > 0.0, "tube triangle {tri:?} faces inward");
            }
        }
        // The wrist section is a plausible size (semi-axes of 1.2–4 cm), the cap a small island.
        for r in arm.radii {
            assert!((0.012..0.04).contains(&r), "{:?}", arm.radii);
        }
        let cap = arm.cap_faces.iter().filter(|&&c| c).count();
        assert!(cap > 8 && cap < 200, "{cap} cap faces");
    }
}
