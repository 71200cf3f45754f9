//! Templates as OBJ files: `v`, `vt` and triangles `f v/vt v/vt v/vt` (docs/conventions.md §3).
//!
//! A vertex may own several texture coordinates (a seam): positions and texture coordinates are
//! indexed separately, exactly as the file does. Reading first scans the file line by line so that
//! every problem (no `vt`, a polygon that is not a triangle, an index out of range, a vertex in no
//! face) is reported with its line; the data itself is then read back with `tobj` and put back in
//! the file's own vertex order, which the rig's per-vertex tensors refer to.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Error, Result};
use crate::io::write_atomic;

/// A triangle mesh with texture coordinates: the topology and UV layout of a template.
#[derive(Clone, Debug, PartialEq)]
pub struct TemplateMesh {
    /// Vertex positions (metres).
    pub positions: Vec<[f32; 3]>,
    /// Texture coordinates (u right, v up, as OBJ), each in [0, 1].
    pub uvs: Vec<[f32; 2]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// The same triangles as texture-coordinate indices.
    pub face_uvs: Vec<[u32; 3]>,
}

impl TemplateMesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    /// Checks the invariants every other part relies on; `what` names the mesh in errors.
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |m: String| Error::InvalidArgument(format!("{what}: {m}"));
        if self.faces.is_empty() {
            return Err(bad("no triangles".into()));
        }
        if self.faces.len() != self.face_uvs.len() {
            return Err(bad(format!(
                "{} triangles but {} texture-coordinate triangles",
                self.faces.len(),
                self.face_uvs.len()
            )));
        }
        let (nv, nt) = (self.positions.len() as u32, self.uvs.len() as u32);
        let mut used = vec![false; self.positions.len()];
        for (f, (tri, tuv)) in self.faces.iter().zip(&self.face_uvs).enumerate() {
            for k in 0..3 {
                if tri[k] >= nv {
                    return Err(bad(format!(
                        "triangle {f} refers to vertex {} of {nv}",
                        tri[k]
                    )));
                }
                if tuv[k] >= nt {
                    return Err(bad(format!(
                        "triangle {f} refers to texture coordinate {} of {nt}",
                        tuv[k]
                    )));
                }
                used[tri[k] as usize] = true;
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(bad(format!("triangle {f} {tri:?} repeats a vertex")));
            }
        }
        if let Some(v) = used.iter().position(|u| !u) {
            return Err(bad(format!(
                "vertex {v} lies in no triangle (every template vertex must be on the surface)"
            )));
        }
        for (i, p) in self.positions.iter().enumerate() {
            if p.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!("vertex {i} is not finite: {p:?}")));
            }
        }
        for (i, t) in self.uvs.iter().enumerate() {
            if t.iter().any(|x| !x.is_finite() || *x < 0.0 || *x > 1.0) {
                return Err(bad(format!(
                    "texture coordinate {i} = {t:?} lies outside [0, 1]"
                )));
            }
        }
        Ok(())
    }

    /// For each vertex, the texture coordinates it owns (one, or several along a seam), in
    /// increasing index order.
    pub fn vertex_uvs(&self) -> Vec<Vec<u32>> {
        let mut out: Vec<Vec<u32>> = vec![Vec::new(); self.positions.len()];
        for (tri, tuv) in self.faces.iter().zip(&self.face_uvs) {
            for k in 0..3 {
                let list = &mut out[tri[k] as usize];
                if !list.contains(&tuv[k]) {
                    list.push(tuv[k]);
                }
            }
        }
        for list in &mut out {
            list.sort_unstable();
        }
        out
    }

    /// A 64-bit FNV-1a hash (16 hex digits) of the UV layout: vertex and texture-coordinate
    /// counts, triangles and texture coordinates (not the positions). docs/conventions.md §2 keeps
    /// `template = name + hash` in a weights file so a model is used with the layout it learnt.
    pub fn layout_hash(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |x: u32| {
            for b in x.to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        eat(self.positions.len() as u32);
        eat(self.uvs.len() as u32);
        for (f, t) in self.faces.iter().zip(&self.face_uvs) {
            f.iter().chain(t).for_each(|&i| eat(i));
        }
        for t in &self.uvs {
            eat(t[0].to_bits());
            eat(t[1].to_bits());
        }
        format!("{h:016x}")
    }

    /// The same topology with other positions (e.g. a posed hand).
    pub fn with_positions(&self, positions: Vec<[f32; 3]>) -> Result<Self> {
        if positions.len() != self.positions.len() {
            return Err(Error::InvalidArgument(format!(
                "{} positions given for a mesh of {} vertices",
                positions.len(),
                self.positions.len()
            )));
        }
        Ok(Self {
            positions,
            ..self.clone()
        })
    }

    /// Writes the mesh as OBJ text (`v`, `vt`, `f v/vt ...`), `comments` first as `#` lines.
    pub fn to_obj_string(&self, comments: &[String]) -> String {
        let mut s = String::with_capacity(64 * (self.positions.len() + self.faces.len()));
        for c in comments {
            for line in c.lines() {
                let _ = writeln!(s, "# {line}");
            }
        }
        for p in &self.positions {
            let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
        }
        for t in &self.uvs {
            let _ = writeln!(s, "vt {} {}", t[0], t[1]);
        }
        for (f, t) in self.faces.iter().zip(&self.face_uvs) {
            let _ = writeln!(
                s,
                "f {}/{} {}/{} {}/{}",
                f[0] + 1,
                t[0] + 1,
                f[1] + 1,
                t[1] + 1,
                f[2] + 1,
                t[2] + 1
            );
        }
        s
    }

    /// Writes the mesh to `path` atomically.
    pub fn write_obj(&self, path: &Path, comments: &[String]) -> Result<()> {
        write_atomic(path, self.to_obj_string(comments).as_bytes())
    }

    /// Reads an OBJ template (see the module documentation for what is checked).
    pub fn read_obj(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_obj_str(path, &text)
    }

    /// Parses OBJ text; `path` only names the source in errors.
    pub fn from_obj_str(path: &Path, text: &str) -> Result<Self> {
        let scan = scan_obj(path, text)?;
        let options = tobj::LoadOptions {
            single_index: false,
            triangulate: false,
            ignore_points: true,
            ignore_lines: true,
        };
        let (models, _materials) =
            tobj::load_obj_buf(&mut std::io::Cursor::new(text.as_bytes()), &options, |_| {
                Ok(Default::default())
            })
            .map_err(|e| Error::format(path, format!("tobj could not read it: {e}")))?;
        // tobj renumbers vertices per model in first-use order; the scan knows the file's own
        // indices of every face corner, so the two together restore the file's order.
        let mut positions = vec![[f32::NAN; 3]; scan.vertex_count];
        let mut uvs = vec![[f32::NAN; 2]; scan.uv_count];
        let mut corner = 0usize;
        for model in &models {
            let m = &model.mesh;
            if m.indices.len() != m.texcoord_indices.len() {
                return Err(Error::format(
                    path,
                    format!(
                        "object '{}' has faces without texture coordinates",
                        model.name
                    ),
                ));
            }
            for (&vi, &ti) in m.indices.iter().zip(&m.texcoord_indices) {
                let Some(&(ov, ot)) = scan.corners.get(corner) else {
                    return Err(Error::format(
                        path,
                        "tobj returned more face corners than the file has",
                    ));
                };
                let (vi, ti) = (vi as usize, ti as usize);
                let p = m.positions.get(3 * vi..3 * vi + 3);
                let t = m.texcoords.get(2 * ti..2 * ti + 2);
                let (Some(p), Some(t)) = (p, t) else {
                    return Err(Error::format(path, "tobj returned an index out of range"));
                };
                positions[ov as usize] = [p[0], p[1], p[2]];
                uvs[ot as usize] = [t[0], t[1]];
                corner += 1;
            }
        }
        if corner != scan.corners.len() {
            return Err(Error::format(
                path,
                format!(
                    "tobj returned {corner} face corners, the file has {}",
                    scan.corners.len()
                ),
            ));
        }
        if let Some(i) = uvs.iter().position(|t| t[0].is_nan()) {
            return Err(Error::format(
                path,
                format!(
                    "texture coordinate {} (line {}) is used by no face",
                    i + 1,
                    scan.uv_lines[i]
                ),
            ));
        }
        let faces = scan
            .corners
            .chunks_exact(3)
            .map(|c| [c[0].0, c[1].0, c[2].0])
            .collect();
        let face_uvs = scan
            .corners
            .chunks_exact(3)
            .map(|c| [c[0].1, c[1].1, c[2].1])
            .collect();
        let mesh = Self {
            positions,
            uvs,
            faces,
            face_uvs,
        };
        if let Some(i) = mesh.positions.iter().position(|p| p[0].is_nan()) {
            return Err(Error::format(
                path,
                format!(
                    "vertex {} (line {}) lies in no face: every template vertex must be on the surface",
                    i + 1,
                    scan.vertex_lines[i]
                ),
            ));
        }
        mesh.validate(&path.display().to_string())
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(mesh)
    }
}

struct ObjScan {
    vertex_count: usize,
    uv_count: usize,
    vertex_lines: Vec<usize>,
    uv_lines: Vec<usize>,
    /// (vertex, texture coordinate) of every face corner, 0-based, in file order.
    corners: Vec<(u32, u32)>,
}

/// Resolves a 1-based (or negative, relative) OBJ index against `count` elements seen so far.
fn resolve(raw: &str, count: usize) -> Option<usize> {
    let i: i64 = raw.parse().ok()?;
    let r = if i > 0 {
        i - 1
    } else if i < 0 {
        count as i64 + i
    } else {
        return None;
    };
    (0..count as i64).contains(&r).then_some(r as usize)
}

fn scan_obj(path: &Path, text: &str) -> Result<ObjScan> {
    let mut scan = ObjScan {
        vertex_count: 0,
        uv_count: 0,
        vertex_lines: Vec::new(),
        uv_lines: Vec::new(),
        corners: Vec::new(),
    };
    let at = |line: usize, m: String| Error::format(path, format!("line {line}: {m}"));
    let mut joined = String::new();
    let mut start_line = 0;
    for (i, raw) in text.lines().enumerate() {
        // OBJ allows a line to continue on the next after a backslash.
        if joined.is_empty() {
            start_line = i + 1;
        }
        if let Some(head) = raw.strip_suffix('\\') {
            joined.push_str(head);
            joined.push(' ');
            continue;
        }
        joined.push_str(raw);
        let line = std::mem::take(&mut joined);
        let line = line.split('#').next().unwrap_or("");
        let mut words = line.split_whitespace();
        let Some(kind) = words.next() else { continue };
        let n = start_line;
        match kind {
            "v" => {
                scan.vertex_count += 1;
                scan.vertex_lines.push(n);
            }
            "vt" => {
                scan.uv_count += 1;
                scan.uv_lines.push(n);
            }
            "f" => {
                let refs: Vec<&str> = words.collect();
                if refs.len() != 3 {
                    return Err(at(
                        n,
                        format!(
                            "a face with {} corners; a template must be triangles only \
                             (triangulate it first)",
                            refs.len()
                        ),
                    ));
                }
                for r in refs {
                    let mut parts = r.split('/');
                    let v = parts.next().unwrap_or("");
                    let t = parts.next().unwrap_or("");
                    if t.is_empty() {
                        return Err(at(
                            n,
                            format!(
                                "face corner '{r}' has no texture coordinate: a template needs \
                                 `f v/vt` with a UV layout"
                            ),
                        ));
                    }
                    let vi = resolve(v, scan.vertex_count).ok_or_else(|| {
                        at(
                            n,
                            format!(
                                "face corner '{r}': vertex index {v} is out of range \
                                 ({} vertices defined so far)",
                                scan.vertex_count
                            ),
                        )
                    })?;
                    let ti = resolve(t, scan.uv_count).ok_or_else(|| {
                        at(
                            n,
                            format!(
                                "face corner '{r}': texture coordinate index {t} is out of range \
                                 ({} defined so far)",
                                scan.uv_count
                            ),
                        )
                    })?;
                    scan.corners.push((vi as u32, ti as u32));
                }
            }
            _ => {}
        }
    }
    if scan.uv_count == 0 {
        return Err(Error::format(
            path,
            "no texture coordinates (`vt` lines): a template needs a UV layout",
        ));
    }
    if scan.corners.is_empty() {
        return Err(Error::format(path, "no faces"));
    }
    Ok(scan)
}
