//! Importing a WebXR hand (glTF binary with the 25 joints of the WebXR Hand Input spec) into a
//! template directory: `generic-hand.obj` + `generic-hand-rig.safetensors`.
//!
//! What it does, in order:
//! - reads the skinned mesh (one node with a mesh and a skin), applies the node's world transform;
//! - welds the glTF vertices (split along normal and UV seams) by exact position: each welded
//!   vertex keeps every distinct texture coordinate it had (`f v/vt`), and its skin weights
//!   (which must agree across the copies); glTF's v axis points down, OBJ's up, so v ← 1 − v;
//! - orders vertices and texture coordinates by first use in the triangle list;
//! - takes the bind pose from the inverse bind matrices, the hierarchy from the WebXR names
//!   (the glTF file lists the joints flat), and keeps the joint frames (−Z along the bone toward
//!   the tip, −Y out of the palm, as the WebXR spec defines them);
//! - maps the joints to FreiHAND's 21 keypoints (see [`KEYPOINT_SOURCES`]); a fingertip keypoint
//!   is where the distal bone's axis, continued through the WebXR tip joint (which sits inside the
//!   fingertip), leaves the skin: the tip of the finger as FreiHAND annotates it;
//! - sets the anatomical degrees of freedom and their limits ([`dof_table`]);
//! - fits the regressor ([`crate::hand::regressor`]).

use std::collections::HashMap;
use std::path::Path;

use glam::{DMat3, DMat4, DVec3};

use crate::error::{Error, Result};
use crate::hand::obj::TemplateMesh;
use crate::hand::regressor::fit_regressor;
use crate::hand::rig::{Dof, Rig, DOF_NAMES};
use crate::hand::skinning::{HandModel, TEMPLATE_OBJ, TEMPLATE_RIG};

/// The WebXR hand joints, in the rig's order, with their parents.
pub const WEBXR_JOINTS: [(&str, i32); 25] = [
    ("wrist", -1),
    ("thumb-metacarpal", 0),
    ("thumb-phalanx-proximal", 1),
    ("thumb-phalanx-distal", 2),
    ("thumb-tip", 3),
    ("index-finger-metacarpal", 0),
    ("index-finger-phalanx-proximal", 5),
    ("index-finger-phalanx-intermediate", 6),
    ("index-finger-phalanx-distal", 7),
    ("index-finger-tip", 8),
    ("middle-finger-metacarpal", 0),
    ("middle-finger-phalanx-proximal", 10),
    ("middle-finger-phalanx-intermediate", 11),
    ("middle-finger-phalanx-distal", 12),
    ("middle-finger-tip", 13),
    ("ring-finger-metacarpal", 0),
    ("ring-finger-phalanx-proximal", 15),
    ("ring-finger-phalanx-intermediate", 16),
    ("ring-finger-phalanx-distal", 17),
    ("ring-finger-tip", 18),
    ("pinky-finger-metacarpal", 0),
    ("pinky-finger-phalanx-proximal", 20),
    ("pinky-finger-phalanx-intermediate", 21),
    ("pinky-finger-phalanx-distal", 22),
    ("pinky-finger-tip", 23),
];

/// FreiHAND keypoint ← WebXR joint. Tips (marked `true`) are moved out to the skin along the
/// distal bone; the others are the joint centres.
pub const KEYPOINT_SOURCES: [(&str, bool); 21] = [
    ("wrist", false),
    ("thumb-metacarpal", false),
    ("thumb-phalanx-proximal", false),
    ("thumb-phalanx-distal", false),
    ("thumb-tip", true),
    ("index-finger-phalanx-proximal", false),
    ("index-finger-phalanx-intermediate", false),
    ("index-finger-phalanx-distal", false),
    ("index-finger-tip", true),
    ("middle-finger-phalanx-proximal", false),
    ("middle-finger-phalanx-intermediate", false),
    ("middle-finger-phalanx-distal", false),
    ("middle-finger-tip", true),
    ("ring-finger-phalanx-proximal", false),
    ("ring-finger-phalanx-intermediate", false),
    ("ring-finger-phalanx-distal", false),
    ("ring-finger-tip", true),
    ("pinky-finger-phalanx-proximal", false),
    ("pinky-finger-phalanx-intermediate", false),
    ("pinky-finger-phalanx-distal", false),
    ("pinky-finger-tip", true),
];

/// The degrees of freedom in [`DOF_NAMES`] order: (joint, axis in the joint frame, limits in
/// radians). Axes follow the WebXR frames: flexion turns the bone's −Z toward −Y (the palm
/// side), i.e. about −X; spread about +Y moves it toward the thumb; the thumb's CMC abducts about
/// +Y (out of the palm plane toward the palm side) and rolls about its bone.
pub fn dof_table() -> [(&'static str, DVec3, [f64; 2]); 21] {
    let flex = DVec3::NEG_X;
    let spread = DVec3::Y;
    let roll = DVec3::NEG_Z;
    [
        ("thumb-metacarpal", flex, [-0.4, 0.9]),
        ("thumb-metacarpal", spread, [-0.3, 0.9]),
        ("thumb-metacarpal", roll, [-0.35, 0.6]),
        ("thumb-phalanx-proximal", flex, [-0.3, 1.0]),
        ("thumb-phalanx-distal", flex, [-0.4, 1.4]),
        ("index-finger-phalanx-proximal", flex, [-0.35, 1.6]),
        ("index-finger-phalanx-proximal", spread, [-0.3, 0.45]),
        ("index-finger-phalanx-intermediate", flex, [-0.05, 1.8]),
        ("index-finger-phalanx-distal", flex, [-0.15, 1.3]),
        ("middle-finger-phalanx-proximal", flex, [-0.35, 1.6]),
        ("middle-finger-phalanx-proximal", spread, [-0.3, 0.3]),
        ("middle-finger-phalanx-intermediate", flex, [-0.05, 1.8]),
        ("middle-finger-phalanx-distal", flex, [-0.15, 1.3]),
        ("ring-finger-phalanx-proximal", flex, [-0.35, 1.6]),
        ("ring-finger-phalanx-proximal", spread, [-0.35, 0.25]),
        ("ring-finger-phalanx-intermediate", flex, [-0.05, 1.8]),
        ("ring-finger-phalanx-distal", flex, [-0.15, 1.3]),
        ("pinky-finger-phalanx-proximal", flex, [-0.35, 1.6]),
        ("pinky-finger-phalanx-proximal", spread, [-0.5, 0.2]),
        ("pinky-finger-phalanx-intermediate", flex, [-0.05, 1.8]),
        ("pinky-finger-phalanx-distal", flex, [-0.15, 1.3]),
    ]
}

/// Which shape scales apply to a joint: 0 palm, 1 thumb … 5 little.
fn joint_ray(name: &str) -> i32 {
    let ray = match name.split('-').next().unwrap_or("") {
        "thumb" => 1,
        "index" => 2,
        "middle" => 3,
        "ring" => 4,
        "pinky" => 5,
        _ => 0,
    };
    if ray > 1 && name.ends_with("metacarpal") {
        0
    } else {
        ray
    }
}

/// The imported template and rig.
pub struct Imported {
    pub template: TemplateMesh,
    pub rig: Rig,
}

/// Converts a WebXR hand GLB (`source` names it in the rig's metadata).
pub fn import_glb(path: &Path, source: &str) -> Result<Imported> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let fail = |m: String| Error::format(path, m);
    let gltf = gltf::Gltf::from_slice(&bytes).map_err(|e| fail(format!("not a glTF file: {e}")))?;
    let blob = gltf.blob.as_deref();
    let get = |b: gltf::Buffer| match b.source() {
        gltf::buffer::Source::Bin => blob,
        gltf::buffer::Source::Uri(_) => None,
    };
    let doc = &gltf.document;
    // World matrices of all nodes.
    let mut parent = vec![None; doc.nodes().len()];
    for n in doc.nodes() {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    let local: Vec<DMat4> = doc
        .nodes()
        .map(|n| glam::Mat4::from_cols_array_2d(&n.transform().matrix()).as_dmat4())
        .collect();
    let world = |mut i: usize| {
        let mut m = local[i];
        while let Some(p) = parent[i] {
            m = local[p] * m;
            i = p;
        }
        m
    };
    let node = doc
        .nodes()
        .find(|n| n.mesh().is_some() && n.skin().is_some())
        .ok_or_else(|| fail("no node with both a mesh and a skin".into()))?;
    let (Some(mesh), Some(skin)) = (node.mesh(), node.skin()) else {
        return Err(fail("no skinned mesh".into()));
    };
    let mesh_world = world(node.index());
    // Skin: glTF joint slot → rig joint, bind matrices (mesh space).
    let skin_names: Vec<String> = skin
        .joints()
        .map(|j| j.name().unwrap_or("").to_string())
        .collect();
    let by_name: HashMap<&str, usize> = WEBXR_JOINTS
        .iter()
        .enumerate()
        .map(|(i, (n, _))| (*n, i))
        .collect();
    let slot_to_joint: Vec<Option<usize>> = skin_names
        .iter()
        .map(|n| by_name.get(n.as_str()).copied())
        .collect();
    for (name, _) in WEBXR_JOINTS {
        if !skin_names.iter().any(|n| n == name) {
            return Err(fail(format!(
                "the skin has no joint '{name}' (a WebXR hand has 25 named joints; found {})",
                skin_names.join(", ")
            )));
        }
    }
    let ibm: Vec<DMat4> = skin
        .reader(get)
        .read_inverse_bind_matrices()
        .ok_or_else(|| fail("the skin has no inverse bind matrices".into()))?
        .map(|m| glam::Mat4::from_cols_array_2d(&m).as_dmat4())
        .collect();
    if ibm.len() != skin_names.len() {
        return Err(fail("inverse bind matrices do not match the joints".into()));
    }
    let mut bind = vec![DMat4::IDENTITY; 25];
    for (slot, j) in slot_to_joint.iter().enumerate() {
        if let Some(j) = j {
            bind[*j] = mesh_world * ibm[slot].inverse();
        }
    }
    // Geometry.
    let mut corners: Vec<(DVec3, [f32; 2], [f32; 25])> = Vec::new();
    let mut tris: Vec<[usize; 3]> = Vec::new();
    for prim in mesh.primitives() {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            return Err(fail(format!(
                "primitive mode {:?}: triangles only",
                prim.mode()
            )));
        }
        let r = prim.reader(get);
        let pos: Vec<[f32; 3]> = r
            .read_positions()
            .ok_or_else(|| fail("a primitive without positions".into()))?
            .collect();
        let uv: Vec<[f32; 2]> = r
            .read_tex_coords(0)
            .ok_or_else(|| fail("a primitive without TEXCOORD_0".into()))?
            .into_f32()
            .collect();
        let joints: Vec<[u16; 4]> = r
            .read_joints(0)
            .ok_or_else(|| fail("a primitive without JOINTS_0".into()))?
            .into_u16()
            .collect();
        let weights: Vec<[f32; 4]> = r
            .read_weights(0)
            .ok_or_else(|| fail("a primitive without WEIGHTS_0".into()))?
            .into_f32()
            .collect();
        let base = corners.len();
        for i in 0..pos.len() {
            let p = mesh_world.transform_point3(DVec3::from(pos[i].map(|x| x as f64)));
            let mut w = [0.0f32; 25];
            for k in 0..4 {
                let slot = joints[i][k] as usize;
                let wk = weights[i][k];
                if wk == 0.0 {
                    continue;
                }
                let j = slot_to_joint.get(slot).copied().flatten().ok_or_else(|| {
                    fail(format!(
                        "vertex {i} is weighted to skin slot {slot}, not a WebXR joint"
                    ))
                })?;
                w[j] += wk;
            }
            let sum: f32 = w.iter().sum();
            if sum <= 0.0 {
                return Err(fail(format!("vertex {i} has no skin weight")));
            }
            w.iter_mut().for_each(|x| *x /= sum);
            corners.push((p, [uv[i][0], 1.0 - uv[i][1]], w));
        }
        let idx: Vec<u32> = match r.read_indices() {
            Some(i) => i.into_u32().collect(),
            None => (0..pos.len() as u32).collect(),
        };
        if idx.len() % 3 != 0 {
            return Err(fail("index count is not a multiple of 3".into()));
        }
        for t in idx.chunks_exact(3) {
            let t = [t[0] as usize, t[1] as usize, t[2] as usize];
            if t.iter().any(|&i| i >= pos.len()) {
                return Err(fail("an index out of range".into()));
            }
            tris.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    // Weld by exact position, first use order.
    let key = |p: DVec3| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
    let mut vmap: HashMap<[u64; 3], u32> = HashMap::new();
    let mut tmap: HashMap<(u32, [u32; 2]), u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    let mut skin_rows: Vec<[f32; 25]> = Vec::new();
    let mut faces = Vec::new();
    let mut face_uvs = Vec::new();
    for t in &tris {
        let mut f = [0u32; 3];
        let mut ft = [0u32; 3];
        for k in 0..3 {
            let (p, uv, w) = &corners[t[k]];
            let next = positions.len() as u32;
            let vi = *vmap.entry(key(*p)).or_insert(next);
            if vi == next {
                positions.push([p.x as f32, p.y as f32, p.z as f32]);
                skin_rows.push(*w);
            } else {
                let d = skin_rows[vi as usize]
                    .iter()
                    .zip(w)
                    .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
                if d > 1e-3 {
                    return Err(fail(format!(
                        "copies of vertex at {p:?} have different skin weights (by {d})"
                    )));
                }
            }
            let nt = uvs.len() as u32;
            let ti = *tmap
                .entry((vi, [uv[0].to_bits(), uv[1].to_bits()]))
                .or_insert(nt);
            if ti == nt {
                uvs.push(*uv);
            }
            f[k] = vi;
            ft[k] = ti;
        }
        faces.push(f);
        face_uvs.push(ft);
    }
    let template = TemplateMesh {
        positions,
        uvs,
        faces,
        face_uvs,
    };
    template.validate(&path.display().to_string())?;
    // Rig.
    let bind_positions: Vec<DVec3> = bind.iter().map(|m| m.w_axis.truncate()).collect();
    let bind_frames: Vec<DMat3> = bind
        .iter()
        .map(|m| orthonormalise(DMat3::from_mat4(*m)))
        .collect();
    let mut keypoint_rest = Vec::with_capacity(21);
    let mut keypoint_joint = Vec::with_capacity(21);
    for (name, tip) in KEYPOINT_SOURCES {
        let j = by_name[name];
        if tip {
            let d = bind_positions[j - 1];
            let dir = (bind_positions[j] - d).normalize();
            let hit = ray_exit(&template, d, dir).ok_or_else(|| {
                fail(format!(
                    "the axis of the bone ending at {name} never leaves the mesh"
                ))
            })?;
            keypoint_rest.push(hit);
            keypoint_joint.push(j - 1);
        } else {
            keypoint_rest.push(bind_positions[j]);
            keypoint_joint.push(j);
        }
    }
    let dofs = dof_table()
        .iter()
        .map(|(name, axis, limits)| Dof {
            joint: by_name[name],
            axis: *axis,
            limits: *limits,
        })
        .collect();
    let v = template.vertex_count();
    let mut info = std::collections::BTreeMap::new();
    info.insert("source".to_string(), source.to_string());
    info.insert("side".to_string(), "right".to_string());
    info.insert(
        "units".to_string(),
        "metres, template frame of the glTF file".to_string(),
    );
    let rig = Rig {
        joint_names: WEBXR_JOINTS.iter().map(|(n, _)| n.to_string()).collect(),
        parents: WEBXR_JOINTS.iter().map(|(_, p)| *p).collect(),
        bind_positions,
        bind_frames,
        joint_ray: WEBXR_JOINTS.iter().map(|(n, _)| joint_ray(n)).collect(),
        skin_weights: skin_rows.iter().flatten().copied().collect(),
        keypoint_rest,
        keypoint_joint,
        regressor: vec![0.0; 21 * v],
        dofs,
        info,
    };
    debug_assert_eq!(DOF_NAMES.len(), rig.dofs.len());
    let mut model = HandModel::new(template, rig)?;
    model.rig.regressor = fit_regressor(&model, 0x5eed)?;
    Ok(Imported {
        template: model.template,
        rig: model.rig,
    })
}

/// Writes an imported template into `dir`: OBJ, rig, licence and provenance.
pub fn write_template_dir(
    imported: &Imported,
    dir: &Path,
    source: &str,
    licence: Option<&str>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let t = &imported.template;
    let comments = vec![
        format!("i2uv hand template converted from {source}"),
        "units: metres; v/vt/f v/vt; right hand; see weights/hand/README.md".to_string(),
        format!(
            "{} vertices, {} texture coordinates, {} triangles",
            t.vertex_count(),
            t.uvs.len(),
            t.face_count()
        ),
    ];
    t.write_obj(&dir.join(TEMPLATE_OBJ), &comments)?;
    imported.rig.write(&dir.join(TEMPLATE_RIG))?;
    if let Some(l) = licence {
        crate::io::write_atomic(&dir.join("LICENSE"), l.as_bytes())?;
    }
    Ok(())
}

/// Nearest rotation to `m` (Gram–Schmidt on its columns; the bind frames are rotations up to
/// float noise).
fn orthonormalise(m: DMat3) -> DMat3 {
    let x = m.x_axis.normalize();
    let y = (m.y_axis - x * x.dot(m.y_axis)).normalize();
    let z = x.cross(y);
    DMat3::from_cols(x, y, z)
}

/// First intersection of the ray `o + t·d`, t > 0, with the mesh surface (Möller–Trumbore).
pub fn ray_exit(mesh: &TemplateMesh, o: DVec3, d: DVec3) -> Option<DVec3> {
    let p = |i: u32| DVec3::from(mesh.positions[i as usize].map(|x| x as f64));
    let mut best: Option<f64> = None;
    for f in &mesh.faces {
        let (a, b, c) = (p(f[0]), p(f[1]), p(f[2]));
        let e1 = b - a;
        let e2 = c - a;
        let h = d.cross(e2);
        let det = e1.dot(h);
        if det.abs() < 1e-14 {
            continue;
        }
        let s = o - a;
        let u = s.dot(h) / det;
        let q = s.cross(e1);
        let v = d.dot(q) / det;
        if !(0.0..=1.0).contains(&u) || v < 0.0 || u + v > 1.0 {
            continue;
        }
        let t = e2.dot(q) / det;
        if t > 1e-9 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    }
    best.map(|t| o + d * t)
}
