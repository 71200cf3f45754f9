//! Contact sheets: samples with their ground truth drawn over them, the mesh wireframe (edges
//! hidden behind the hand's depth map left out) and the 21 joints with their bones.

use std::collections::HashSet;

use image::{Rgb, RgbImage};

use crate::hand::render::{keypoint_colour, KEYPOINT_BONES};
use crate::hand::Intrinsics;

/// What to draw over one image.
pub struct Overlay<'a> {
    pub image: &'a RgbImage,
    /// Intrinsics of `image`.
    pub k: &'a Intrinsics,
    pub joints: &'a [[f32; 3]],
    pub vertices: &'a [[f32; 3]],
    /// Edges of the mesh ([`edges`]).
    pub edges: &'a [[u32; 2]],
    /// The hand's depth map (metres, 0 off the hand), when known: hidden edges are skipped.
    pub depth: Option<&'a [f32]>,
    /// The mask (255 seen, 128 hidden by something else), when known: the mesh is drawn fainter
    /// where something hides the hand.
    pub mask: Option<&'a image::GrayImage>,
}

/// The unique edges of a triangle list.
pub fn edges(faces: &[[u32; 3]]) -> Vec<[u32; 2]> {
    let mut set = HashSet::new();
    let mut out = Vec::new();
    for f in faces {
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            let key = [a.min(b), a.max(b)];
            if set.insert(key) {
                out.push(key);
            }
        }
    }
    out
}

fn blend(img: &mut RgbImage, x: i64, y: i64, colour: [u8; 3], alpha: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for k in 0..3 {
        p[k] = (p[k] as f32 * (1.0 - alpha) + colour[k] as f32 * alpha).round() as u8;
    }
}

fn disc(img: &mut RgbImage, cx: f64, cy: f64, radius: f64, colour: [u8; 3], alpha: f32) {
    let r = radius.ceil() as i64 + 1;
    for y in (cy.floor() as i64 - r)..=(cy.floor() as i64 + r) {
        for x in (cx.floor() as i64 - r)..=(cx.floor() as i64 + r) {
            let d = (x as f64 - cx).hypot(y as f64 - cy);
            // One pixel of soft edge.
            let a = (radius + 0.5 - d).clamp(0.0, 1.0) as f32;
            if a > 0.0 {
                blend(img, x, y, colour, alpha * a);
            }
        }
    }
}

/// `image` with the overlay drawn on it.
pub fn annotate(o: &Overlay) -> RgbImage {
    let mut img = o.image.clone();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let scale = (w.min(h) as f64 / 256.0).max(0.5);
    let project = |p: [f32; 3]| {
        let z = p[2] as f64;
        [
            o.k.fx * p[0] as f64 / z + o.k.cx,
            o.k.fy * p[1] as f64 / z + o.k.cy,
            z,
        ]
    };
    let px: Vec<[f64; 3]> = o.vertices.iter().map(|&v| project(v)).collect();
    draw_edges(&mut img, &px, o.edges, MESH_COLOUR, |k, z| {
        if let Some(d) = o.depth {
            if d[k] > 0.0 && z > d[k] as f64 + 0.004 {
                return None;
            }
        }
        let hidden = o
            .mask
            .is_some_and(|m| m.as_raw()[k] == crate::synth::MASK_HIDDEN);
        Some(if hidden { 0.12 } else { 0.3 })
    });
    let joints: Vec<[f64; 2]> = o
        .joints
        .iter()
        .map(|&j| {
            let p = project(j);
            [p[0], p[1]]
        })
        .collect();
    skeleton(&mut img, &joints, None, scale);
    img
}

/// The wireframe's colour in every picture.
const MESH_COLOUR: [u8; 3] = [70, 225, 255];

/// Draws `edges` between the vertices at `px` (pixels x, y and a depth), each pixel once, at the
/// opacity `alpha(pixel index, depth there)` gives, or not where it gives `None`.
fn draw_edges(
    img: &mut RgbImage,
    px: &[[f64; 3]],
    edges: &[[u32; 2]],
    colour: [u8; 3],
    alpha: impl Fn(usize, f64) -> Option<f32>,
) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut drawn = vec![false; w * h];
    for e in edges {
        let (Some(&a), Some(&b)) = (px.get(e[0] as usize), px.get(e[1] as usize)) else {
            continue;
        };
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        // A non-finite vertex (untrained weights) draws nothing rather than a line to nowhere.
        if !len.is_finite() {
            continue;
        }
        let steps = (len * 2.0).ceil().clamp(1.0, 1e5) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let x = a[0] + (b[0] - a[0]) * t;
            let y = a[1] + (b[1] - a[1]) * t;
            let (xi, yi) = (x.round() as i64, y.round() as i64);
            if xi < 0 || yi < 0 || xi >= w as i64 || yi >= h as i64 {
                continue;
            }
            let k = yi as usize * w + xi as usize;
            if drawn[k] {
                continue;
            }
            if let Some(opacity) = alpha(k, a[2] + (b[2] - a[2]) * t) {
                drawn[k] = true;
                blend(img, xi, yi, colour, opacity);
            }
        }
    }
}

/// Draws the wireframe of `edges` ([`edges`]) between the vertices at `px` (pixels), as the
/// contact sheets draw a mesh.
pub fn wireframe(img: &mut RgbImage, px: &[[f64; 2]], edges: &[[u32; 2]], alpha: f32) {
    let px: Vec<[f64; 3]> = px.iter().map(|p| [p[0], p[1], 0.0]).collect();
    draw_edges(img, &px, edges, MESH_COLOUR, |_, _| Some(alpha));
}

/// Draws the 21 joints at `joints` (pixels) with their bones: in the keypoint colours, or all
/// in `colour`. `scale` sizes the strokes (1 for a 256-pixel picture).
pub fn skeleton(img: &mut RgbImage, joints: &[[f64; 2]], colour: Option<[u8; 3]>, scale: f64) {
    let paint = |k: usize| colour.unwrap_or_else(|| keypoint_colour(k));
    for &(a, b) in KEYPOINT_BONES.iter() {
        let (Some(p), Some(q)) = (joints.get(a), joints.get(b)) else {
            continue;
        };
        let len = (q[0] - p[0]).hypot(q[1] - p[1]);
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            disc(
                img,
                p[0] + (q[0] - p[0]) * t,
                p[1] + (q[1] - p[1]) * t,
                0.9 * scale,
                paint(b),
                0.5,
            );
        }
    }
    for (k, j) in joints.iter().enumerate() {
        disc(img, j[0], j[1], 2.6 * scale, [255, 255, 255], 1.0);
        disc(img, j[0], j[1], 1.8 * scale, paint(k), 1.0);
    }
}

/// Tiles in a grid of `cols` columns with `gap` white pixels between them.
pub fn contact_sheet(tiles: &[RgbImage], cols: usize, gap: u32) -> RgbImage {
    let cols = cols.max(1).min(tiles.len().max(1));
    let rows = tiles.len().div_ceil(cols).max(1);
    let tw = tiles.iter().map(|t| t.width()).max().unwrap_or(1);
    let th = tiles.iter().map(|t| t.height()).max().unwrap_or(1);
    let width = cols as u32 * tw + (cols as u32 + 1) * gap;
    let height = rows as u32 * th + (rows as u32 + 1) * gap;
    let mut sheet = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    for (i, t) in tiles.iter().enumerate() {
        let x = gap + (i % cols) as u32 * (tw + gap);
        let y = gap + (i / cols) as u32 * (th + gap);
        image::imageops::replace(&mut sheet, t, x as i64, y as i64);
    }
    sheet
}
