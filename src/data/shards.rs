//! Label shards: `labels/%05d.safetensors`, one row per sample in every tensor. Built by the
//! writer ([`ShardBuilder`]) and read by the training loader and by `eval` ([`ShardFile`]).
//!
//! A shard comes from outside: every shape, dtype and length in its header is checked before
//! it is used, and every error names the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::Dtype;

use crate::error::{Error, Result};
use crate::hand::Side;

/// The tensors of a label shard (n = samples in the shard), all little-endian.
pub const LABEL_TENSORS: [(&str, &str); 15] = [
    ("index", "i64 [n]: the sample's index in the dataset"),
    ("side", "i32 [n]: 0 right, 1 left"),
    ("K", "f32 [n, 3, 3]: intrinsics of the S × S image (pixel centres at integers)"),
    ("camera_K", "f32 [n, 3, 3]: the virtual full camera (640 × 480)"),
    ("crop", "f32 [n, 3]: the crop in that camera's pixels: x0, y0, size (K = crop of camera_K resized to S)"),
    ("joints3d", "f32 [n, 21, 3]: FreiHAND-order joints (the template's regressor on `vertices`), camera frame, metres"),
    ("joints2d", "f32 [n, 21, 2]: their projection with K (pixels)"),
    ("joints_visible", "u8 [n, 21]: 1 where the joint's pixel shows the hand (not an occluder or the forearm)"),
    ("vertices", "f32 [n, V, 3]: the template's vertices, camera frame, metres"),
    ("vertices_fine", "f32 [n, Vf, 3]: the fine topology with its surface detail (what is drawn)"),
    ("pose", "f32 [n, 24]: global axis-angle + 21 joint angles (HandPose::to_vector)"),
    ("shape", "f32 [n, 14]: scale, palm length, width, thickness, 5 finger lengths, 5 finger thicknesses"),
    ("translation", "f32 [n, 3]: vertices = HandModel::pose(pose, shape, side).vertices + translation"),
    ("visible_fraction", "f32 [n]: share of the hand's silhouette that is seen"),
    ("hand_pixels", "i32 [n]: pixels of the hand's silhouette"),
];

/// The tensor whose first dimension gives a shard's sample count (every reader needs it).
const COUNT_TENSOR: &str = "K";

/// Label rows of one shard, accumulated as little-endian bytes.
pub struct ShardBuilder {
    /// Index of the shard's first sample in the dataset.
    pub start: u64,
    /// Rows completed.
    pub count: u64,
    columns: BTreeMap<&'static str, (Dtype, Vec<usize>, Vec<u8>)>,
}

impl ShardBuilder {
    pub fn new(start: u64) -> Self {
        Self {
            start,
            count: 0,
            columns: BTreeMap::new(),
        }
    }

    /// Appends the current row's value of tensor `name` (`dims`: its shape without the row).
    pub fn push(&mut self, name: &'static str, dtype: Dtype, dims: &[usize], bytes: &[u8]) {
        let e = self
            .columns
            .entry(name)
            .or_insert_with(|| (dtype, dims.to_vec(), Vec::new()));
        e.2.extend_from_slice(bytes);
    }

    pub fn f32s(&mut self, name: &'static str, dims: &[usize], values: impl Iterator<Item = f32>) {
        let bytes: Vec<u8> = values.flat_map(f32::to_le_bytes).collect();
        self.push(name, Dtype::F32, dims, &bytes);
    }

    /// Ends the current row.
    pub fn end_row(&mut self) {
        self.count += 1;
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let n = self.count as usize;
        let views = self
            .columns
            .iter()
            .map(|(name, (dtype, dims, bytes))| {
                let mut shape = vec![n];
                shape.extend_from_slice(dims);
                safetensors::tensor::TensorView::new(*dtype, shape, bytes)
                    .map(|v| (name.to_string(), v))
                    .map_err(|e| Error::format(path, format!("tensor '{name}': {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        // One key: a HashMap's order is random, and the same seed must give the same bytes.
        let meta = std::collections::HashMap::from([(
            "i2uv".to_string(),
            format!(
                "{{\"format\": \"i2uv-synth-labels\", \"start\": {}, \"count\": {}}}",
                self.start, self.count
            ),
        )]);
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| Error::format(path, e.to_string()))?;
        std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
    }
}

/// Decodes little-endian values of any float or integer dtype a label may have to f32.
fn decode(dtype: Dtype, b: &[u8]) -> std::result::Result<Vec<f32>, String> {
    fn words<const N: usize>(b: &[u8]) -> impl Iterator<Item = [u8; N]> + '_ {
        b.chunks_exact(N).map(|c| {
            let mut w = [0; N];
            w.copy_from_slice(c);
            w
        })
    }
    Ok(match dtype {
        Dtype::F32 => words::<4>(b).map(f32::from_le_bytes).collect(),
        Dtype::F64 => words::<8>(b)
            .map(|w| f64::from_le_bytes(w) as f32)
            .collect(),
        Dtype::I32 => words::<4>(b)
            .map(|w| i32::from_le_bytes(w) as f32)
            .collect(),
        Dtype::I64 => words::<8>(b)
            .map(|w| i64::from_le_bytes(w) as f32)
            .collect(),
        Dtype::U8 => b.iter().map(|&x| x as f32).collect(),
        Dtype::I8 => b.iter().map(|&x| x as i8 as f32).collect(),
        other => return Err(format!("dtype {other:?} not read")),
    })
}

/// A memory-mapped label shard.
pub struct ShardFile {
    path: PathBuf,
    map: memmap2::Mmap,
    count: usize,
}

impl ShardFile {
    /// Maps `path` and checks its header: a readable safetensors file whose tensors all have
    /// one row per sample (the first dimension of `K`).
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // SAFETY: read-only map of a file we do not modify; a file truncated underneath would
        // fault, the usual caveat of mapped reads.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
        let mut s = Self {
            path: path.to_path_buf(),
            map,
            count: 0,
        };
        let t = s.tensors()?;
        let count = t
            .tensor(COUNT_TENSOR)
            .map_err(|e| s.bad(format!("tensor '{COUNT_TENSOR}': {e}")))?
            .shape()
            .first()
            .copied()
            .ok_or_else(|| s.bad(format!("tensor '{COUNT_TENSOR}' has no sample dimension")))?;
        if count == 0 {
            return Err(s.bad("an empty label shard".into()));
        }
        for (name, view) in t.tensors() {
            if view.shape().first() != Some(&count) {
                return Err(s.bad(format!(
                    "tensor '{name}' has shape {:?}, not one row for each of the {count} samples",
                    view.shape()
                )));
            }
        }
        s.count = count;
        Ok(s)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Samples in the shard.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn bad(&self, message: String) -> Error {
        Error::format(&self.path, message)
    }

    fn tensors(&self) -> Result<safetensors::SafeTensors<'_>> {
        safetensors::SafeTensors::deserialize(&self.map)
            .map_err(|e| self.bad(format!("not a readable label shard: {e}")))
    }

    /// Row `i` of tensor `name` as f32.
    pub fn f32_row(&self, name: &str, i: usize) -> Result<Vec<f32>> {
        if i >= self.count {
            return Err(self.bad(format!("row {i} of a shard of {}", self.count)));
        }
        let t = self.tensors()?;
        let v = t
            .tensor(name)
            .map_err(|e| self.bad(format!("tensor '{name}': {e}")))?;
        // `open` checked that the first dimension is the sample count, and safetensors that
        // the data holds the whole shape.
        let row = v.data().len() / self.count;
        decode(v.dtype(), &v.data()[i * row..(i + 1) * row])
            .map_err(|m| self.bad(format!("tensor '{name}': {m}")))
    }

    /// Row `i` of tensor `name` as 3-vectors, checking there are `expect` of them if given.
    pub fn points_row(&self, name: &str, i: usize, expect: Option<usize>) -> Result<Vec<[f32; 3]>> {
        let v = self.f32_row(name, i)?;
        if v.len() % 3 != 0 || expect.is_some_and(|n| v.len() != 3 * n) {
            return Err(self.bad(format!(
                "tensor '{name}': {} values a sample, not {} points of 3",
                v.len(),
                expect.map_or("whole".to_string(), |n| n.to_string())
            )));
        }
        Ok(points(&v))
    }

    /// The side of sample `i` (`side`: 0 right, 1 left).
    pub fn side(&self, i: usize) -> Result<Side> {
        match self.f32_row("side", i)?.as_slice() {
            [v] => side_of(*v).ok_or_else(|| {
                self.bad(format!(
                    "sample {i}: side {v}, expected 0 (right) or 1 (left)"
                ))
            }),
            v => Err(self.bad(format!("tensor 'side': {} values a sample, not 1", v.len()))),
        }
    }

    /// Sample `i`'s intrinsics `K` (3 × 3).
    pub fn k(&self, i: usize) -> Result<[[f64; 3]; 3]> {
        let k = self.f32_row("K", i)?;
        if k.len() != 9 {
            return Err(self.bad(format!(
                "tensor 'K': {} values a sample, not 3 × 3",
                k.len()
            )));
        }
        Ok([0, 1, 2].map(|r| [0, 1, 2].map(|c| k[3 * r + c] as f64)))
    }
}

/// A side label: exactly 0 or 1.
pub fn side_of(v: f32) -> Option<Side> {
    if v == 0.0 {
        Some(Side::Right)
    } else if v == 1.0 {
        Some(Side::Left)
    } else {
        None
    }
}

/// Flat values as 3-vectors.
pub fn points(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}
