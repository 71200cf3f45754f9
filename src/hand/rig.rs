//! The rig of a template: skeleton, skin, keypoint regressor and joint limits, as one safetensors
//! file.
//!
//! | tensor | dtype, shape | meaning |
//! | --- | --- | --- |
//! | `joint_parents` | I32 `[J]` | parent of each joint, −1 for the root; a parent comes before its children |
//! | `bind_positions` | F32 `[J, 3]` | joint centres at rest (template frame, metres) |
//! | `bind_frames` | F32 `[J, 3, 3]` | joint frames at rest, row-major; column k is local axis k (WebXR: −Z along the bone toward the tip, −Y out of the palm) |
//! | `joint_ray` | I32 `[J]` | what the shape scales treat the bone as: 0 palm (wrist, finger metacarpals), 1 thumb … 5 little |
//! | `skin_weights` | F32 `[V, J]` | linear-blend-skinning weights, rows sum to 1 |
//! | `keypoint_rest` | F32 `[21, 3]` | the 21 FreiHAND keypoints at rest (docs/conventions.md §4) |
//! | `keypoint_joint` | I32 `[21]` | the joint each keypoint moves with |
//! | `regressor` | F32 `[21, V]` | J = R · V: keypoints from vertices |
//! | `dof_joint` | I32 `[D]` | joint each degree of freedom rotates, in [`DOF_NAMES`] order |
//! | `dof_axis` | F32 `[D, 3]` | its rotation axis in the joint's frame |
//! | `dof_limits` | F32 `[D, 2]` | its range in radians |
//!
//! Metadata: `format = i2uv-hand-rig`, `joint_names`, `keypoint_names`, `dof_names`
//! (comma-separated), `side` (`right`: left hands are mirrored), `source`.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use glam::{DMat3, DVec3};

use crate::error::{Error, Result};
use crate::io::write_atomic;

pub const RIG_FORMAT: &str = "i2uv-hand-rig";

/// The 21 keypoints in FreiHAND order (docs/conventions.md §4).
pub const KEYPOINT_NAMES: [&str; 21] = [
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "little_mcp",
    "little_pip",
    "little_dip",
    "little_tip",
];

/// The articulated degrees of freedom, in the order of [`crate::hand::HandPose::dofs`].
pub const DOF_NAMES: [&str; 21] = [
    "thumb_cmc_flex",
    "thumb_cmc_abduct",
    "thumb_cmc_roll",
    "thumb_mcp_flex",
    "thumb_ip_flex",
    "index_mcp_flex",
    "index_mcp_spread",
    "index_pip_flex",
    "index_dip_flex",
    "middle_mcp_flex",
    "middle_mcp_spread",
    "middle_pip_flex",
    "middle_dip_flex",
    "ring_mcp_flex",
    "ring_mcp_spread",
    "ring_pip_flex",
    "ring_dip_flex",
    "little_mcp_flex",
    "little_mcp_spread",
    "little_pip_flex",
    "little_dip_flex",
];

/// One rotational degree of freedom of a joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dof {
    pub joint: usize,
    /// Unit axis in the joint's rest frame; a positive angle turns right-handedly about it.
    pub axis: DVec3,
    /// [min, max] in radians.
    pub limits: [f64; 2],
}

#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    pub joint_names: Vec<String>,
    pub parents: Vec<i32>,
    pub bind_positions: Vec<DVec3>,
    pub bind_frames: Vec<DMat3>,
    pub joint_ray: Vec<i32>,
    /// Dense [V, J] skinning weights.
    pub skin_weights: Vec<f32>,
    pub keypoint_rest: Vec<DVec3>,
    pub keypoint_joint: Vec<usize>,
    /// Dense [21, V] regressor.
    pub regressor: Vec<f32>,
    pub dofs: Vec<Dof>,
    /// Free-form provenance (`source`, `licence`, …), kept in the file's metadata.
    pub info: BTreeMap<String, String>,
}

impl Rig {
    pub fn joint_count(&self) -> usize {
        self.parents.len()
    }

    pub fn vertex_count(&self) -> usize {
        self.skin_weights.len() / self.joint_count().max(1)
    }

    /// Checks every size and invariant against a template of `vertices` vertices.
    pub fn validate(&self, vertices: usize, what: &str) -> Result<()> {
        let bad = |m: String| Error::InvalidArgument(format!("{what}: {m}"));
        let j = self.parents.len();
        if j == 0 {
            return Err(bad("no joints".into()));
        }
        for (name, len) in [
            ("joint_names", self.joint_names.len()),
            ("bind_positions", self.bind_positions.len()),
            ("bind_frames", self.bind_frames.len()),
            ("joint_ray", self.joint_ray.len()),
        ] {
            if len != j {
                return Err(bad(format!("{name} has {len} entries for {j} joints")));
            }
        }
        for (k, &p) in self.parents.iter().enumerate() {
            if k == 0 && p != -1 {
                return Err(bad(format!(
                    "joint 0 must be the root (parent −1), has {p}"
                )));
            }
            if k > 0 && (p < 0 || p as usize >= k) {
                return Err(bad(format!(
                    "joint {k} ({}) has parent {p}: parents must come before their children",
                    self.joint_names[k]
                )));
            }
        }
        for (k, f) in self.bind_frames.iter().enumerate() {
            let err = (f.transpose() * *f - DMat3::IDENTITY)
                .to_cols_array()
                .iter()
                .fold(0.0f64, |m, x| m.max(x.abs()));
            if err > 1e-3 || f.determinant() < 0.0 {
                return Err(bad(format!(
                    "bind_frames[{k}] ({}) is not a rotation (orthonormality error {err:.1e})",
                    self.joint_names[k]
                )));
            }
        }
        if self.skin_weights.len() != vertices * j {
            return Err(bad(format!(
                "skin_weights has {} values, expected [{vertices}, {j}] for the template",
                self.skin_weights.len()
            )));
        }
        for v in 0..vertices {
            let row = &self.skin_weights[v * j..(v + 1) * j];
            let sum: f32 = row.iter().sum();
            if row.iter().any(|w| !w.is_finite() || *w < 0.0) || (sum - 1.0).abs() > 1e-3 {
                return Err(bad(format!(
                    "skin_weights row {v} must be non-negative and sum to 1 (sums to {sum})"
                )));
            }
        }
        if self.keypoint_rest.len() != 21 || self.keypoint_joint.len() != 21 {
            return Err(bad(
                "keypoint_rest and keypoint_joint need 21 entries".into()
            ));
        }
        if let Some(k) = self.keypoint_joint.iter().position(|&b| b >= j) {
            return Err(bad(format!("keypoint_joint[{k}] is not a joint")));
        }
        if self.regressor.len() != 21 * vertices {
            return Err(bad(format!(
                "regressor has {} values, expected [21, {vertices}]",
                self.regressor.len()
            )));
        }
        if self.dofs.len() != DOF_NAMES.len() {
            return Err(bad(format!(
                "{} degrees of freedom, expected {} ({})",
                self.dofs.len(),
                DOF_NAMES.len(),
                DOF_NAMES.join(", ")
            )));
        }
        for (d, dof) in self.dofs.iter().enumerate() {
            if dof.joint == 0 || dof.joint >= j {
                return Err(bad(format!(
                    "dof {} rotates joint {}, which is the root or not a joint",
                    DOF_NAMES[d], dof.joint
                )));
            }
            if (dof.axis.length() - 1.0).abs() > 1e-3 || dof.limits[0] > dof.limits[1] {
                return Err(bad(format!(
                    "dof {}: axis {:?} must be a unit vector and limits {:?} ordered",
                    DOF_NAMES[d], dof.axis, dof.limits
                )));
            }
        }
        Ok(())
    }

    /// Per-vertex sparse skin: (joint, weight) with weight > 0.
    pub fn sparse_weights(&self) -> Vec<Vec<(usize, f64)>> {
        let j = self.joint_count();
        self.skin_weights
            .chunks_exact(j)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, w)| **w > 0.0)
                    .map(|(k, w)| (k, *w as f64))
                    .collect()
            })
            .collect()
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let j = self.joint_count();
        let v = self.vertex_count();
        let mut t = Tensors::default();
        t.i32("joint_parents", vec![j], self.parents.clone());
        t.f32(
            "bind_positions",
            vec![j, 3],
            self.bind_positions
                .iter()
                .flat_map(|p| p.to_array())
                .map(|x| x as f32)
                .collect(),
        );
        t.f32(
            "bind_frames",
            vec![j, 3, 3],
            self.bind_frames
                .iter()
                .flat_map(|f| f.transpose().to_cols_array())
                .map(|x| x as f32)
                .collect(),
        );
        t.i32("joint_ray", vec![j], self.joint_ray.clone());
        t.f32("skin_weights", vec![v, j], self.skin_weights.clone());
        t.f32(
            "keypoint_rest",
            vec![21, 3],
            self.keypoint_rest
                .iter()
                .flat_map(|p| p.to_array())
                .map(|x| x as f32)
                .collect(),
        );
        t.i32(
            "keypoint_joint",
            vec![21],
            self.keypoint_joint.iter().map(|&b| b as i32).collect(),
        );
        t.f32("regressor", vec![21, v], self.regressor.clone());
        let d = self.dofs.len();
        t.i32(
            "dof_joint",
            vec![d],
            self.dofs.iter().map(|x| x.joint as i32).collect(),
        );
        t.f32(
            "dof_axis",
            vec![d, 3],
            self.dofs
                .iter()
                .flat_map(|x| x.axis.to_array())
                .map(|x| x as f32)
                .collect(),
        );
        t.f32(
            "dof_limits",
            vec![d, 2],
            self.dofs
                .iter()
                .flat_map(|x| x.limits)
                .map(|x| x as f32)
                .collect(),
        );
        let mut meta: HashMap<String, String> = self.info.clone().into_iter().collect();
        meta.insert("format".into(), RIG_FORMAT.into());
        meta.insert("joint_names".into(), self.joint_names.join(","));
        meta.insert("keypoint_names".into(), KEYPOINT_NAMES.join(","));
        meta.insert("dof_names".into(), DOF_NAMES.join(","));
        meta.entry("side".into()).or_insert_with(|| "right".into());
        t.serialize(meta)
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let bytes = self
            .to_bytes()
            .map_err(|e| Error::format(path, e.to_string()))?;
        write_atomic(path, &bytes)
    }

    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes).map_err(|e| Error::format(path, e.to_string()))
    }

    /// Parses a rig file; errors name the tensor and the expected and found shape.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let bad = |m: String| Error::InvalidArgument(m);
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e}")))?;
        match meta.get("format").map(String::as_str) {
            Some(RIG_FORMAT) => {}
            other => {
                return Err(bad(format!(
                    "metadata format is {other:?}, expected \"{RIG_FORMAT}\""
                )))
            }
        }
        if meta.get("side").is_some_and(|s| s != "right") {
            return Err(bad(
                "a rig must describe a right hand (side = right); left hands are mirrored".into(),
            ));
        }
        let names = |key: &str| -> Vec<String> {
            meta.get(key)
                .map(|s| s.split(',').map(str::to_string).collect())
                .unwrap_or_default()
        };
        let dof_names = names("dof_names");
        if dof_names != DOF_NAMES {
            return Err(bad(format!(
                "metadata dof_names must be exactly {} (found {})",
                DOF_NAMES.join(","),
                dof_names.join(",")
            )));
        }
        let parents = get_i32(&st, "joint_parents", None)?;
        let j = parents.1[0];
        let joint_names = names("joint_names");
        if joint_names.len() != j {
            return Err(bad(format!(
                "metadata joint_names has {} names for {j} joints",
                joint_names.len()
            )));
        }
        let positions = get_f32(&st, "bind_positions", Some(&[j, 3]))?;
        let frames = get_f32(&st, "bind_frames", Some(&[j, 3, 3]))?;
        let ray = get_i32(&st, "joint_ray", Some(&[j]))?;
        let skin = get_f32(&st, "skin_weights", None)?;
        if skin.1.len() != 2 || skin.1[1] != j {
            return Err(bad(format!(
                "tensor skin_weights has shape {:?}, expected [V, {j}]",
                skin.1
            )));
        }
        let v = skin.1[0];
        let kp = get_f32(&st, "keypoint_rest", Some(&[21, 3]))?;
        let kj = get_i32(&st, "keypoint_joint", Some(&[21]))?;
        let regressor = get_f32(&st, "regressor", Some(&[21, v]))?;
        let d = DOF_NAMES.len();
        let dj = get_i32(&st, "dof_joint", Some(&[d]))?;
        let da = get_f32(&st, "dof_axis", Some(&[d, 3]))?;
        let dl = get_f32(&st, "dof_limits", Some(&[d, 2]))?;
        let vec3 = |x: &[f32]| DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64);
        let index = |name: &str, i: usize, x: i32| -> Result<usize> {
            usize::try_from(x).map_err(|_| bad(format!("{name}[{i}] = {x} is negative")))
        };
        let rig = Rig {
            joint_names,
            parents: parents.0,
            bind_positions: positions.0.chunks_exact(3).map(vec3).collect(),
            bind_frames: frames
                .0
                .chunks_exact(9)
                .map(|m| {
                    let m: Vec<f64> = m.iter().map(|&x| x as f64).collect();
                    DMat3::from_cols_array(&[m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]])
                })
                .collect(),
            joint_ray: ray.0,
            skin_weights: skin.0,
            keypoint_rest: kp.0.chunks_exact(3).map(vec3).collect(),
            keypoint_joint: kj
                .0
                .iter()
                .enumerate()
                .map(|(i, &x)| index("keypoint_joint", i, x))
                .collect::<Result<_>>()?,
            regressor: regressor.0,
            dofs: (0..d)
                .map(|i| {
                    Ok(Dof {
                        joint: index("dof_joint", i, dj.0[i])?,
                        axis: vec3(&da.0[3 * i..3 * i + 3]),
                        limits: [dl.0[2 * i] as f64, dl.0[2 * i + 1] as f64],
                    })
                })
                .collect::<Result<_>>()?,
            info: meta
                .iter()
                .filter(|(k, _)| {
                    !matches!(
                        k.as_str(),
                        "format" | "joint_names" | "keypoint_names" | "dof_names"
                    )
                })
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect(),
        };
        rig.validate(v, "rig")?;
        Ok(rig)
    }
}

#[derive(Default)]
struct Tensors {
    entries: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>,
}

impl Tensors {
    fn f32(&mut self, name: &str, shape: Vec<usize>, data: Vec<f32>) {
        let bytes = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.entries
            .push((name.into(), safetensors::Dtype::F32, shape, bytes));
    }

    fn i32(&mut self, name: &str, shape: Vec<usize>, data: Vec<i32>) {
        let bytes = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.entries
            .push((name.into(), safetensors::Dtype::I32, shape, bytes));
    }

    fn serialize(&self, meta: HashMap<String, String>) -> Result<Vec<u8>> {
        let views = self
            .entries
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                    .map(|v| (name.clone(), v))
                    .map_err(|e| Error::InvalidArgument(format!("tensor {name}: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| Error::InvalidArgument(e.to_string()))?;
        Ok(canonical_header(bytes))
    }
}

/// Rewrites a safetensors header with its keys sorted (the crate writes its metadata in hash
/// order), so the same rig always gives the same bytes. Returns the input if anything is off.
fn canonical_header(bytes: Vec<u8>) -> Vec<u8> {
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
    else {
        return bytes;
    };
    let Some(header) = bytes.get(8..8 + len) else {
        return bytes;
    };
    let Ok(value) = serde_json::from_slice::<BTreeMap<String, serde_json::Value>>(header) else {
        return bytes;
    };
    let sorted: BTreeMap<String, serde_json::Value> = value
        .into_iter()
        .map(|(k, v)| match v {
            serde_json::Value::Object(m) => {
                let inner: BTreeMap<String, serde_json::Value> = m.into_iter().collect();
                (k, serde_json::to_value(inner).unwrap_or_default())
            }
            other => (k, other),
        })
        .collect();
    let Ok(mut text) = serde_json::to_string(&sorted) else {
        return bytes;
    };
    if text.len() > len {
        return bytes;
    }
    // Same content, same length: pad with spaces as safetensors does.
    while text.len() < len {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(bytes.len());
    out.extend_from_slice(&bytes[..8]);
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + len..]);
    out
}

fn view<'a>(
    st: &'a safetensors::SafeTensors<'a>,
    name: &str,
    shape: Option<&[usize]>,
) -> Result<safetensors::tensor::TensorView<'a>> {
    let v = st
        .tensor(name)
        .map_err(|_| Error::InvalidArgument(format!("tensor {name} is missing")))?;
    if let Some(shape) = shape {
        if v.shape() != shape {
            return Err(Error::InvalidArgument(format!(
                "tensor {name} has shape {:?}, expected {shape:?}",
                v.shape()
            )));
        }
    }
    Ok(v)
}

fn get_f32(
    st: &safetensors::SafeTensors,
    name: &str,
    shape: Option<&[usize]>,
) -> Result<(Vec<f32>, Vec<usize>)> {
    let v = view(st, name, shape)?;
    let data = match v.dtype() {
        safetensors::Dtype::F64 => v
            .data()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
        dtype => crate::model::weights::decode(dtype, v.data())
            .map_err(|m| Error::InvalidArgument(format!("tensor {name}: {m}")))?,
    };
    if let Some(i) = data.iter().position(|x: &f32| !x.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "tensor {name}: element {i} is not finite"
        )));
    }
    Ok((data, v.shape().to_vec()))
}

fn get_i32(
    st: &safetensors::SafeTensors,
    name: &str,
    shape: Option<&[usize]>,
) -> Result<(Vec<i32>, Vec<usize>)> {
    let v = view(st, name, shape)?;
    let data = match v.dtype() {
        safetensors::Dtype::I32 => v
            .data()
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        safetensors::Dtype::I64 => v
            .data()
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as i32)
            .collect(),
        other => {
            return Err(Error::InvalidArgument(format!(
                "tensor {name} has dtype {other:?}, expected I32 or I64"
            )))
        }
    };
    if shape.is_none() && v.shape().len() != 1 {
        return Err(Error::InvalidArgument(format!(
            "tensor {name} has shape {:?}, expected one dimension",
            v.shape()
        )));
    }
    Ok((data, v.shape().to_vec()))
}
