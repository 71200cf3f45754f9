//! Photographic backgrounds from `--backgrounds DIR`: every JPEG or PNG below DIR, in sorted
//! order (so a sample's choice depends only on its seed and the set of files), decoded on first
//! use, shrunk to at most [`MAX_SIDE`] pixels and cached.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::RgbImage;

use crate::error::{Error, Result};
use crate::synth::Fnv;

/// Longest side of a cached photograph.
pub const MAX_SIDE: u32 = 768;
/// Photographs kept decoded at once.
const CACHE: usize = 192;

/// Which part of which photograph a sample shows (drawn by the scene sampler).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PhotoCrop {
    pub photo: usize,
    /// Side of the square crop as a fraction of the photo's shorter side.
    pub scale: f64,
    /// Top-left corner as a fraction of the free room on each axis.
    pub at: [f64; 2],
    pub flip: bool,
}

pub struct PhotoLibrary {
    pub root: PathBuf,
    pub files: Vec<PathBuf>,
    cache: HashMap<usize, Arc<RgbImage>>,
    order: VecDeque<usize>,
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("jpg" | "jpeg" | "png")
    )
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for e in entries {
        let path = e.map_err(|e| Error::io(dir, e))?.path();
        if path.is_dir() {
            collect(&path, out)?;
        } else if is_image(&path) {
            out.push(path);
        }
    }
    Ok(())
}

impl PhotoLibrary {
    pub fn open(root: &Path) -> Result<Self> {
        let mut files = Vec::new();
        collect(root, &mut files)?;
        files.sort();
        if files.is_empty() {
            return Err(Error::InvalidArgument(format!(
                "--backgrounds {}: no .jpg, .jpeg or .png files",
                root.display()
            )));
        }
        Ok(Self {
            root: root.to_path_buf(),
            files,
            cache: HashMap::new(),
            order: VecDeque::new(),
        })
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// A hash of the file names (relative to the root) and sizes: recorded in meta.json.
    pub fn fingerprint(&self) -> String {
        let mut h = Fnv::default();
        for f in &self.files {
            let rel = f.strip_prefix(&self.root).unwrap_or(f);
            h.write(rel.to_string_lossy().as_bytes());
            let len = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
            h.write(&len.to_le_bytes());
        }
        format!("{:016x}", h.finish())
    }

    pub fn name(&self, i: usize) -> String {
        let f = &self.files[i];
        f.strip_prefix(&self.root)
            .unwrap_or(f)
            .to_string_lossy()
            .into_owned()
    }

    fn photo(&mut self, i: usize) -> Result<Arc<RgbImage>> {
        if let Some(p) = self.cache.get(&i) {
            return Ok(p.clone());
        }
        let path = &self.files[i];
        let img = image::open(path)
            .map_err(|e| Error::format(path, format!("cannot read the background: {e}")))?
            .to_rgb8();
        let (w, h) = img.dimensions();
        let img = if w.max(h) > MAX_SIDE {
            let k = MAX_SIDE as f64 / w.max(h) as f64;
            image::imageops::resize(
                &img,
                ((w as f64 * k).round() as u32).max(1),
                ((h as f64 * k).round() as u32).max(1),
                image::imageops::FilterType::Triangle,
            )
        } else {
            img
        };
        let img = Arc::new(img);
        if self.order.len() >= CACHE {
            if let Some(old) = self.order.pop_front() {
                self.cache.remove(&old);
            }
        }
        self.cache.insert(i, img.clone());
        self.order.push_back(i);
        Ok(img)
    }

    /// The crop as `size × size` RGBA (sRGB bytes, alpha 255), bilinearly resampled.
    pub fn render(&mut self, crop: &PhotoCrop, size: usize) -> Result<Vec<u8>> {
        let img = self.photo(crop.photo)?;
        let (w, h) = (img.width() as f64, img.height() as f64);
        let side = (w.min(h) * crop.scale).max(1.0);
        let x0 = (w - side) * crop.at[0];
        let y0 = (h - side) * crop.at[1];
        let step = side / size as f64;
        let mut out = vec![0u8; size * size * 4];
        let raw = img.as_raw();
        let iw = img.width() as usize;
        let ih = img.height() as usize;
        let px = |x: usize, y: usize, c: usize| raw[(y * iw + x) * 3 + c] as f64;
        for r in 0..size {
            let sy = (y0 + (r as f64 + 0.5) * step - 0.5).clamp(0.0, h - 1.0);
            let (y_a, fy) = (sy.floor() as usize, sy - sy.floor());
            let y_b = (y_a + 1).min(ih - 1);
            for c in 0..size {
                let col = if crop.flip { size - 1 - c } else { c };
                let sx = (x0 + (col as f64 + 0.5) * step - 0.5).clamp(0.0, w - 1.0);
                let (x_a, fx) = (sx.floor() as usize, sx - sx.floor());
                let x_b = (x_a + 1).min(iw - 1);
                let o = (r * size + c) * 4;
                for k in 0..3 {
                    let top = px(x_a, y_a, k) * (1.0 - fx) + px(x_b, y_a, k) * fx;
                    let bottom = px(x_a, y_b, k) * (1.0 - fx) + px(x_b, y_b, k) * fx;
                    out[o + k] = (top * (1.0 - fy) + bottom * fy).round() as u8;
                }
                out[o + 3] = 255;
            }
        }
        Ok(out)
    }
}

/// sRGB byte → linear.
pub fn srgb_to_linear(x: u8) -> f32 {
    let c = x as f32 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Mean linear colour of RGBA bytes (every 7th pixel).
pub fn mean_linear(rgba: &[u8]) -> [f32; 3] {
    let mut acc = [0.0f64; 3];
    let mut n = 0usize;
    for px in rgba.chunks_exact(4).step_by(7) {
        for k in 0..3 {
            acc[k] += srgb_to_linear(px[k]) as f64;
        }
        n += 1;
    }
    let n = n.max(1) as f64;
    [
        (acc[0] / n) as f32,
        (acc[1] / n) as f32,
        (acc[2] / n) as f32,
    ]
}
