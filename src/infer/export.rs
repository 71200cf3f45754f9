//! Writing a reconstructed hand: OBJ (coarse and fine), binary glTF 2.0 (.glb, our own writer),
//! JSON (joints, box, side) and an overlay PNG (mesh wireframe and skeleton over the photo).

use std::path::Path;

use image::{Rgb, RgbImage, RgbaImage};
use serde::Serialize;

use super::preprocess::HandBox;
use super::Hand;
use crate::error::{Error, Result};
use crate::hand::render::keypoint_colour;

/// Parent of each of the 21 FreiHAND joints (the wrist is its own).
pub const JOINT_PARENTS: [usize; 21] = [
    0, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19,
];

fn pad4(v: &mut Vec<u8>, byte: u8) {
    while v.len() % 4 != 0 {
        v.push(byte);
    }
}

/// One triangle mesh for [`glb_bytes`].
pub struct GlbMesh<'a> {
    pub name: &'a str,
    pub positions: &'a [[f32; 3]],
    pub faces: &'a [[u32; 3]],
}

/// A binary glTF 2.0 file with one node per mesh (positions and u32 indices).
pub fn glb_bytes(meshes: &[GlbMesh]) -> Result<Vec<u8>> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut gl_meshes = Vec::new();
    let mut nodes = Vec::new();
    for (i, m) in meshes.iter().enumerate() {
        let nv = m.positions.len() as u32;
        if let Some(bad) = m.faces.iter().flatten().find(|&&k| k >= nv) {
            return Err(Error::InvalidArgument(format!(
                "mesh '{}': index {bad} ≥ {nv} vertices",
                m.name
            )));
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in m.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let off = bin.len();
        bin.extend_from_slice(bytemuck::cast_slice(m.positions));
        views.push(serde_json::json!({"buffer": 0, "byteOffset": off,
            "byteLength": bin.len() - off, "target": 34962}));
        pad4(&mut bin, 0);
        let off = bin.len();
        bin.extend_from_slice(bytemuck::cast_slice(m.faces));
        views.push(serde_json::json!({"buffer": 0, "byteOffset": off,
            "byteLength": bin.len() - off, "target": 34963}));
        pad4(&mut bin, 0);
        accessors.push(
            serde_json::json!({"bufferView": 2 * i, "componentType": 5126,
            "count": nv, "type": "VEC3", "min": lo, "max": hi}),
        );
        accessors.push(
            serde_json::json!({"bufferView": 2 * i + 1, "componentType": 5125,
            "count": m.faces.len() * 3, "type": "SCALAR"}),
        );
        gl_meshes.push(serde_json::json!({"name": m.name, "primitives": [{
            "attributes": {"POSITION": 2 * i}, "indices": 2 * i + 1, "mode": 4}]}));
        nodes.push(serde_json::json!({"name": m.name, "mesh": i}));
    }
    let doc = serde_json::json!({
        "asset": {"version": "2.0", "generator": "i2uv"},
        "scene": 0,
        "scenes": [{"nodes": (0..meshes.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": gl_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}],
    });
    let mut json = serde_json::to_vec(&doc).map_err(|e| Error::InvalidArgument(e.to_string()))?;
    pad4(&mut json, b' ');
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&0x4654_6C67u32.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&0x4E4F_534Au32.to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&0x004E_4942u32.to_le_bytes());
    out.extend_from_slice(&bin);
    Ok(out)
}

pub fn write_glb(path: &Path, meshes: &[GlbMesh]) -> Result<()> {
    crate::io::write_atomic(path, &glb_bytes(meshes)?)
}

/// The JSON written beside the meshes.
#[derive(Serialize)]
pub struct HandJson<'a> {
    pub image: String,
    pub side: crate::hand::Side,
    /// The hand box given, if any (pixels: x, y, w, h).
    pub bbox: Option<HandBox>,
    /// The square crop the network saw (pixels).
    pub crop: crate::hand::CropBox,
    /// "metres, camera frame (OpenCV)" or "crop-normalised UV values".
    pub units: &'static str,
    pub root_depth: Option<f64>,
    pub joints3d: &'a [[f32; 3]],
    pub joints2d: &'a [[f32; 2]],
    pub weights_trained: bool,
}

pub fn units(hand: &Hand) -> &'static str {
    if hand.metric {
        "metres, camera frame (OpenCV: x right, y down, z forward)"
    } else {
        "crop-normalised UV values (x = column/S, y = row/S, z = 0.5 + relative depth; docs/conventions.md §3)"
    }
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], a: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (pk, ck) in p.0.iter_mut().zip(c) {
        *pk = (*pk as f32 * (1.0 - a) + ck as f32 * a).round() as u8;
    }
}

fn line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], c: [u8; 3], alpha: f32, width: i64) {
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 100_000);
    for i in 0..=n {
        let t = i as f32 / n as f32;
        let x = (a[0] + t * (b[0] - a[0])).round() as i64;
        let y = (a[1] + t * (b[1] - a[1])).round() as i64;
        for dy in 0..width {
            for dx in 0..width {
                blend(img, x + dx - width / 2, y + dy - width / 2, c, alpha);
            }
        }
    }
}

/// Crop-normalised UV values' x and y (a [`Hand`]'s `uv_coarse` or `uv_fine`) as pixels of the
/// photo the crop was cut from.
pub fn photo_pixels(uv: &[[f32; 3]], crop: &crate::hand::CropBox) -> Vec<[f64; 2]> {
    uv.iter()
        .map(|v| {
            [
                crop.x0 + v[0] as f64 * crop.size,
                crop.y0 + v[1] as f64 * crop.size,
            ]
        })
        .collect()
}

/// The photo with the fine mesh's wireframe, the skeleton and the joints drawn over it.
/// `fine_edges`: the fine topology's edges (`synth::preview::edges` of its faces).
pub fn overlay(photo: &RgbaImage, hand: &Hand, fine_edges: &[[u32; 2]]) -> RgbImage {
    let mut img = RgbImage::from_fn(photo.width(), photo.height(), |x, y| {
        let p = photo.get_pixel(x, y).0;
        Rgb([p[0], p[1], p[2]])
    });
    let px = photo_pixels(&hand.uv_fine, &hand.crop);
    crate::synth::preview::wireframe(&mut img, &px, fine_edges, 0.35);
    let thick = ((photo.width().max(photo.height()) / 300) as i64).max(1);
    for (j, &p) in JOINT_PARENTS.iter().enumerate().skip(1) {
        if j < hand.joints2d.len() {
            line(
                &mut img,
                hand.joints2d[p],
                hand.joints2d[j],
                keypoint_colour(j),
                0.9,
                thick,
            );
        }
    }
    let r = 2 * thick + 1;
    for (j, q) in hand.joints2d.iter().enumerate() {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    blend(
                        &mut img,
                        q[0].round() as i64 + dx,
                        q[1].round() as i64 + dy,
                        keypoint_colour(j),
                        1.0,
                    );
                }
            }
        }
    }
    img
}
