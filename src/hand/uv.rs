//! UV position maps (docs/conventions.md §3): mesh → UV map and UV map → mesh, CPU references and GPU ops.
//!
//! Texel (r, c) of an R×R map sits at u = c/(R−1), v = 1 − r/(R−1) (align_corners=True, OBJ v
//! up). [`UvLayout::build`] rasterises the template's UV triangles once per (template, R): every
//! texel whose centre a triangle covers gets that triangle and its barycentrics (the mask M);
//! texels within `padding` texels of the mask get the triangle of their nearest covered texel with
//! barycentrics extrapolated to their own position (edge padding, never in M); the rest are empty
//! (value 0). `mesh_to_uv` interpolates vertex values with that table, `uv_to_mesh` samples the
//! map bilinearly at each vertex's texture coordinate(s) and averages them.
//!
//! Tensors: vertices [N, V, 3] are `Shape { n: N, c: V, h: 3, w: 1 }`; maps [N, 3, R, R].
//! `uv_to_mesh` is linear in the map with fixed weights, so its backward is the transpose, which
//! [`UvSampler`] also builds (texel → (vertex, weight)) for a gather kernel without atomics.

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};
use crate::hand::obj::TemplateMesh;

/// Edge padding of the maps, in texels, unless asked otherwise.
pub const DEFAULT_PADDING: usize = 3;
/// No triangle.
pub const EMPTY: u32 = u32::MAX;

/// What one texel of a layout holds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Texel {
    /// Triangle index, or [`EMPTY`].
    pub triangle: u32,
    /// Barycentrics of the texel centre in that triangle (extrapolated for padding texels).
    pub bary: [f32; 3],
    /// In the mask (the centre is covered), as opposed to padding.
    pub covered: bool,
}

/// The rasterised UV layout of a template at one resolution.
#[derive(Clone, Debug)]
pub struct UvLayout {
    pub res: usize,
    pub padding: usize,
    pub texels: Vec<Texel>,
    /// Vertex indices of each triangle (copied from the template).
    pub faces: Vec<[u32; 3]>,
    pub vertex_count: usize,
}

fn texel_uv(res: usize, r: usize, c: usize) -> [f64; 2] {
    let s = (res - 1) as f64;
    [c as f64 / s, 1.0 - r as f64 / s]
}

/// Barycentrics of `p` in triangle (a, b, c); `None` if degenerate.
fn barycentric(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> Option<[f64; 3]> {
    let det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
    if det.abs() < 1e-14 {
        return None;
    }
    let l1 = ((p[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (p[1] - a[1])) / det;
    let l2 = ((b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1])) / det;
    Some([1.0 - l1 - l2, l1, l2])
}

/// Distance from `p` to the triangle (a, b, c) in the plane (0 inside).
fn point_triangle_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    if let Some(l) = barycentric(p, a, b, c) {
        if l.iter().all(|&x| x >= 0.0) {
            return 0.0;
        }
    }
    let seg = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
    };
    seg(a, b).min(seg(b, c)).min(seg(c, a))
}

impl UvLayout {
    /// Rasterises `mesh`'s UV layout at R = `res` with `padding` texels of edge padding.
    pub fn build(mesh: &TemplateMesh, res: usize, padding: usize) -> Result<Self> {
        if !(2..=8192).contains(&res) {
            return Err(Error::InvalidArgument(format!(
                "UV map resolution {res} must be in 2..=8192"
            )));
        }
        mesh.validate("template")?;
        let uv = |i: u32| {
            let t = mesh.uvs[i as usize];
            [t[0] as f64, t[1] as f64]
        };
        let s = (res - 1) as f64;
        let mut texels = vec![
            Texel {
                triangle: EMPTY,
                bary: [0.0; 3],
                covered: false,
            };
            res * res
        ];
        // Quality of the current owner (its smallest barycentric): on a shared edge the texel
        // goes to the triangle that contains it most surely.
        let mut owner_score = vec![f64::NEG_INFINITY; res * res];
        let eps = 1e-9;
        for (f, tuv) in mesh.face_uvs.iter().enumerate() {
            let (a, b, c) = (uv(tuv[0]), uv(tuv[1]), uv(tuv[2]));
            // Columns from u, rows from v (row 0 is v = 1).
            let cmin = (a[0].min(b[0]).min(c[0]) * s).floor().max(0.0) as usize;
            let cmax = ((a[0].max(b[0]).max(c[0]) * s).ceil() as usize).min(res - 1);
            let rmin = ((1.0 - a[1].max(b[1]).max(c[1])) * s).floor().max(0.0) as usize;
            let rmax = (((1.0 - a[1].min(b[1]).min(c[1])) * s).ceil() as usize).min(res - 1);
            for r in rmin..=rmax {
                for col in cmin..=cmax {
                    let Some(l) = barycentric(texel_uv(res, r, col), a, b, c) else {
                        continue;
                    };
                    let score = l[0].min(l[1]).min(l[2]);
                    let k = r * res + col;
                    if score >= -eps && score > owner_score[k] {
                        owner_score[k] = score;
                        texels[k] = Texel {
                            triangle: f as u32,
                            bary: [l[0] as f32, l[1] as f32, l[2] as f32],
                            covered: true,
                        };
                    }
                }
            }
        }
        // Edge padding: each uncovered texel within `padding` texels (Euclidean, in texel
        // units) of a UV triangle takes the nearest triangle, with barycentrics extrapolated to
        // its centre. Nearest triangle rather than the triangle of the nearest covered texel: a
        // texel beside a border vertex then extrapolates a triangle incident to that vertex, so
        // bilinear reads at the vertex stay exact to first order.
        if padding > 0 {
            let pf = padding as f64;
            let mut best = vec![f64::INFINITY; res * res];
            for (f, tuv) in mesh.face_uvs.iter().enumerate() {
                // In texel units: x = u·s (columns), y = (1 − v)·s (rows).
                let px = |i: u32| {
                    let t = uv(i);
                    [t[0] * s, (1.0 - t[1]) * s]
                };
                let (a, b, c) = (px(tuv[0]), px(tuv[1]), px(tuv[2]));
                let cmin = (a[0].min(b[0]).min(c[0]) - pf).floor().max(0.0) as usize;
                let cmax = ((a[0].max(b[0]).max(c[0]) + pf).ceil().max(0.0) as usize).min(res - 1);
                let rmin = (a[1].min(b[1]).min(c[1]) - pf).floor().max(0.0) as usize;
                let rmax = ((a[1].max(b[1]).max(c[1]) + pf).ceil().max(0.0) as usize).min(res - 1);
                for r in rmin..=rmax {
                    for col in cmin..=cmax {
                        let k = r * res + col;
                        if texels[k].covered {
                            continue;
                        }
                        let d = point_triangle_distance([col as f64, r as f64], a, b, c);
                        if d <= pf + 1e-9 && d < best[k] {
                            let Some(l) = barycentric(
                                texel_uv(res, r, col),
                                uv(tuv[0]),
                                uv(tuv[1]),
                                uv(tuv[2]),
                            ) else {
                                continue;
                            };
                            best[k] = d;
                            texels[k] = Texel {
                                triangle: f as u32,
                                bary: [l[0] as f32, l[1] as f32, l[2] as f32],
                                covered: false,
                            };
                        }
                    }
                }
            }
        }
        Ok(Self {
            res,
            padding,
            texels,
            faces: mesh.faces.clone(),
            vertex_count: mesh.vertex_count(),
        })
    }

    /// The mask M as 0/1, [R, R] row-major.
    pub fn mask(&self) -> Vec<f32> {
        self.texels
            .iter()
            .map(|t| if t.covered { 1.0 } else { 0.0 })
            .collect()
    }

    pub fn covered_count(&self) -> usize {
        self.texels.iter().filter(|t| t.covered).count()
    }

    pub fn padding_count(&self) -> usize {
        self.texels
            .iter()
            .filter(|t| !t.covered && t.triangle != EMPTY)
            .count()
    }

    /// CPU reference: `values` [N, V, 3] → maps [N, 3, R, R] (f64 accumulation).
    pub fn mesh_to_uv_ref(&self, values: &[f32], n: usize) -> Result<Vec<f32>> {
        let v = self.vertex_count;
        if values.len() != n * v * 3 {
            return Err(Error::shape(
                "mesh_to_uv",
                format!("{} values for [N={n}, V={v}, 3]", values.len()),
            ));
        }
        let plane = self.res * self.res;
        let mut out = vec![0.0f32; n * 3 * plane];
        for b in 0..n {
            let vals = &values[b * v * 3..(b + 1) * v * 3];
            for (k, t) in self.texels.iter().enumerate() {
                if t.triangle == EMPTY {
                    continue;
                }
                let f = self.faces[t.triangle as usize];
                for c in 0..3 {
                    let x: f64 = (0..3)
                        .map(|i| t.bary[i] as f64 * vals[f[i] as usize * 3 + c] as f64)
                        .sum();
                    out[(b * 3 + c) * plane + k] = x as f32;
                }
            }
        }
        Ok(out)
    }

    /// The table the GPU kernel reads: per texel (v0, v1, v2 as u32 bits, b0, b1, b2), with
    /// v0 = [`EMPTY`] for empty texels.
    pub fn gpu_table(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.texels.len() * 6);
        for t in &self.texels {
            if t.triangle == EMPTY {
                out.extend_from_slice(&[
                    f32::from_bits(EMPTY),
                    f32::from_bits(0),
                    f32::from_bits(0),
                ]);
                out.extend_from_slice(&[0.0; 3]);
            } else {
                let f = self.faces[t.triangle as usize];
                out.extend(f.iter().map(|&i| f32::from_bits(i)));
                out.extend_from_slice(&t.bary);
            }
        }
        out
    }
}

/// Bilinear sampling of maps at each vertex's texture coordinates (align_corners=True).
#[derive(Clone, Debug)]
pub struct UvSampler {
    pub res: usize,
    pub vertex_count: usize,
    /// Vertex v's texture coordinates are `uvs[offsets[v]..offsets[v+1]]`.
    pub offsets: Vec<u32>,
    pub uvs: Vec<[f32; 2]>,
}

/// The four bilinear taps (texel index, weight) of texture coordinate `uv` in an R×R map.
pub fn bilinear_taps(res: usize, uv: [f32; 2]) -> [(usize, f32); 4] {
    if res < 2 {
        return [(0, 1.0), (0, 0.0), (0, 0.0), (0, 0.0)];
    }
    let s = (res - 1) as f32;
    let x = (uv[0] * s).clamp(0.0, s);
    let y = ((1.0 - uv[1]) * s).clamp(0.0, s);
    let x0 = (x.floor() as usize).min(res - 2);
    let y0 = (y.floor() as usize).min(res - 2);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    [
        (y0 * res + x0, (1.0 - fx) * (1.0 - fy)),
        (y0 * res + x0 + 1, fx * (1.0 - fy)),
        ((y0 + 1) * res + x0, (1.0 - fx) * fy),
        ((y0 + 1) * res + x0 + 1, fx * fy),
    ]
}

impl UvSampler {
    pub fn new(mesh: &TemplateMesh, res: usize) -> Result<Self> {
        if res < 2 {
            return Err(Error::InvalidArgument(format!(
                "UV map resolution {res} < 2"
            )));
        }
        let lists = mesh.vertex_uvs();
        let mut offsets = vec![0u32];
        let mut uvs = Vec::new();
        for l in &lists {
            uvs.extend(l.iter().map(|&t| mesh.uvs[t as usize]));
            offsets.push(uvs.len() as u32);
        }
        Ok(Self {
            res,
            vertex_count: mesh.vertex_count(),
            offsets,
            uvs,
        })
    }

    /// (texel, weight) taps of vertex `v`, weights already divided by its sample count.
    pub fn taps(&self, v: usize) -> Vec<(usize, f32)> {
        let (a, b) = (self.offsets[v] as usize, self.offsets[v + 1] as usize);
        let inv = 1.0 / (b - a).max(1) as f32;
        self.uvs[a..b]
            .iter()
            .flat_map(|&t| bilinear_taps(self.res, t))
            .map(|(k, w)| (k, w * inv))
            .collect()
    }

    /// The taps of vertex `v` in f64 ([`UvSampler::taps`] as the references take them).
    pub fn taps_ref(&self, v: usize) -> Vec<(usize, f64)> {
        let res = self.res;
        let (a, b) = (self.offsets[v] as usize, self.offsets[v + 1] as usize);
        let inv = 1.0 / (b - a).max(1) as f64;
        let s = (res - 1) as f64;
        let mut out = Vec::with_capacity(4 * (b - a));
        for t in &self.uvs[a..b] {
            let x = (t[0] as f64 * s).clamp(0.0, s);
            let y = ((1.0 - t[1] as f64) * s).clamp(0.0, s);
            let x0 = (x.floor() as usize).min(res - 2);
            let y0 = (y.floor() as usize).min(res - 2);
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            out.extend([
                (y0 * res + x0, (1.0 - fx) * (1.0 - fy) * inv),
                (y0 * res + x0 + 1, fx * (1.0 - fy) * inv),
                ((y0 + 1) * res + x0, (1.0 - fx) * fy * inv),
                ((y0 + 1) * res + x0 + 1, fx * fy * inv),
            ]);
        }
        out
    }

    /// CPU reference in f64: maps [N, 3, R, R] → vertices [N, V, 3].
    pub fn uv_to_mesh_ref(&self, maps: &[f64], n: usize) -> Result<Vec<f64>> {
        let plane = self.res * self.res;
        if maps.len() != n * 3 * plane {
            return Err(Error::shape(
                "uv_to_mesh",
                format!(
                    "{} values for [N={n}, 3, {r}, {r}]",
                    maps.len(),
                    r = self.res
                ),
            ));
        }
        let v = self.vertex_count;
        let mut out = vec![0.0; n * v * 3];
        for i in 0..v {
            let taps = self.taps_ref(i);
            for b in 0..n {
                for c in 0..3 {
                    let m = &maps[(b * 3 + c) * plane..(b * 3 + c + 1) * plane];
                    out[(b * v + i) * 3 + c] = taps.iter().map(|&(k, w)| w * m[k]).sum();
                }
            }
        }
        Ok(out)
    }

    /// CPU reference of the backward in f64: ∂L/∂vertices [N, V, 3] → ∂L/∂maps [N, 3, R, R].
    pub fn uv_to_mesh_backward_ref(&self, grad: &[f64], n: usize) -> Result<Vec<f64>> {
        let v = self.vertex_count;
        if grad.len() != n * v * 3 {
            return Err(Error::shape(
                "uv_to_mesh_backward",
                format!("{} values for [N={n}, V={v}, 3]", grad.len()),
            ));
        }
        let plane = self.res * self.res;
        let mut out = vec![0.0; n * 3 * plane];
        for i in 0..v {
            for (k, w) in self.taps_ref(i) {
                for b in 0..n {
                    for c in 0..3 {
                        out[(b * 3 + c) * plane + k] += w * grad[(b * v + i) * 3 + c];
                    }
                }
            }
        }
        Ok(out)
    }

    /// The transpose: for each texel the (vertex, weight) pairs that read it, CSR.
    pub fn transpose(&self) -> (Vec<u32>, Vec<(u32, f32)>) {
        let plane = self.res * self.res;
        let mut per: Vec<Vec<(u32, f32)>> = vec![Vec::new(); plane];
        for v in 0..self.vertex_count {
            for (k, w) in self.taps(v) {
                if w != 0.0 {
                    match per[k].iter_mut().find(|(u, _)| *u == v as u32) {
                        Some(e) => e.1 += w,
                        None => per[k].push((v as u32, w)),
                    }
                }
            }
        }
        let mut offsets = vec![0u32];
        let mut entries = Vec::new();
        for l in per {
            entries.extend(l);
            offsets.push(entries.len() as u32);
        }
        (offsets, entries)
    }
}

const MESH_TO_UV: &str = "uv_mesh_to_uv.wgsl";
const UV_TO_MESH: &str = "uv_to_mesh.wgsl";
const WORKGROUP: u32 = 256;

crate::uniform_struct! {
    struct MeshToUvParams {
        /// N · R².
        len: u32,
        row: u32,
        plane: u32,
        vertices: u32,
    }
}

crate::uniform_struct! {
    struct UvToMeshParams {
        /// N · V (forward) or N · R² (backward).
        len: u32,
        row: u32,
        res: u32,
        vertices: u32,
    }
}

/// `mesh_to_uv` on the GPU: the layout's table uploaded once, recorded for any batch.
pub struct MeshToUv {
    pub res: usize,
    pub vertex_count: usize,
    table: Tensor,
}

/// The vertex-batch shape [N, V, 3] as a tensor shape.
pub fn vertex_shape(n: usize, v: usize) -> Shape {
    Shape::new(n, v, 3, 1)
}

/// The map-batch shape [N, 3, R, R].
pub fn map_shape(n: usize, res: usize) -> Shape {
    Shape::new(n, 3, res, res)
}

impl MeshToUv {
    pub fn new(ctx: &GpuContext, layout: &UvLayout) -> Result<Self> {
        let table = layout.gpu_table();
        let table = Tensor::from_data(ctx, Shape::flat(table.len()), &table, "uv table")?;
        Ok(Self {
            res: layout.res,
            vertex_count: layout.vertex_count,
            table,
        })
    }

    /// Records vertices [N, V, 3] → maps [N, 3, R, R] (every texel written; empty ones 0).
    pub fn record(&self, rec: &mut Recorder, vertices: &Tensor, out: &Tensor) -> Result<()> {
        let n = vertices.shape().n;
        let want_v = vertex_shape(n, self.vertex_count);
        if vertices.shape() != want_v {
            return Err(Error::shape(
                "mesh_to_uv",
                format!(
                    "vertices {} should be {want_v} ([N, V, 3])",
                    vertices.shape()
                ),
            ));
        }
        let want = map_shape(n, self.res);
        if out.shape() != want {
            return Err(Error::shape(
                "mesh_to_uv",
                format!("output {} should be {want}", out.shape()),
            ));
        }
        let plane = self.res * self.res;
        let len = n * plane;
        let groups = grid_1d(len, WORKGROUP);
        let params = MeshToUvParams {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            plane: plane as u32,
            vertices: self.vertex_count as u32,
        };
        let spec = ShaderSpec::new(
            MESH_TO_UV,
            "mesh_to_uv",
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(&spec, &params, &[&self.table, vertices, out], groups)
    }
}

/// `uv_to_mesh` and its backward on the GPU.
pub struct UvToMesh {
    pub res: usize,
    pub vertex_count: usize,
    /// offsets (V + 1, u32 bits) then (u, v) pairs.
    samples: Tensor,
    /// offsets (R² + 1, u32 bits) then (vertex bits, weight) pairs.
    transpose: Tensor,
}

impl UvToMesh {
    pub fn new(ctx: &GpuContext, sampler: &UvSampler) -> Result<Self> {
        let v = sampler.vertex_count;
        // Offsets count words from the start of the buffer: V + 1 offsets, then 2 per sample.
        let mut s: Vec<f32> = sampler
            .offsets
            .iter()
            .map(|&o| f32::from_bits(v as u32 + 1 + 2 * o))
            .collect();
        s.extend(sampler.uvs.iter().flat_map(|t| [t[0], t[1]]));
        let samples = Tensor::from_data(ctx, Shape::flat(s.len()), &s, "uv samples")?;
        let (offsets, entries) = sampler.transpose();
        let base = offsets.len() as u32;
        let mut t: Vec<f32> = offsets
            .iter()
            .map(|&o| f32::from_bits(base + 2 * o))
            .collect();
        t.extend(entries.iter().flat_map(|&(vi, w)| [f32::from_bits(vi), w]));
        let transpose = Tensor::from_data(ctx, Shape::flat(t.len()), &t, "uv transpose")?;
        Ok(Self {
            res: sampler.res,
            vertex_count: v,
            samples,
            transpose,
        })
    }

    fn check(&self, op: &str, map: &Tensor, verts: &Tensor) -> Result<usize> {
        let n = map.shape().n;
        let want_m = map_shape(n, self.res);
        let want_v = vertex_shape(n, self.vertex_count);
        if map.shape() != want_m || verts.shape() != want_v {
            return Err(Error::shape(
                op,
                format!(
                    "map {} and vertices {} should be {want_m} and {want_v}",
                    map.shape(),
                    verts.shape()
                ),
            ));
        }
        Ok(n)
    }

    /// Records maps [N, 3, R, R] → vertices [N, V, 3].
    pub fn record(&self, rec: &mut Recorder, maps: &Tensor, out: &Tensor) -> Result<()> {
        let n = self.check("uv_to_mesh", maps, out)?;
        let len = n * self.vertex_count;
        let groups = grid_1d(len, WORKGROUP);
        let params = UvToMeshParams {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            res: self.res as u32,
            vertices: self.vertex_count as u32,
        };
        let spec = ShaderSpec::new(
            UV_TO_MESH,
            "uv_to_mesh",
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(&spec, &params, &[&self.samples, maps, out], groups)
    }

    /// Records the backward: ∂L/∂vertices [N, V, 3] → ∂L/∂maps [N, 3, R, R] (overwritten).
    pub fn record_backward(
        &self,
        rec: &mut Recorder,
        grad_vertices: &Tensor,
        grad_maps: &Tensor,
    ) -> Result<()> {
        let n = self.check("uv_to_mesh_backward", grad_maps, grad_vertices)?;
        let len = n * self.res * self.res;
        let groups = grid_1d(len, WORKGROUP);
        let params = UvToMeshParams {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            res: self.res as u32,
            vertices: self.vertex_count as u32,
        };
        let spec = ShaderSpec::new(
            UV_TO_MESH,
            "uv_to_mesh_backward",
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(
            &spec,
            &params,
            &[&self.transpose, grad_vertices, grad_maps],
            groups,
        )
    }
}
