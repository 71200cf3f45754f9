//! A small software rasteriser for pictures of hands (README figures, `i2uv hand --out x.png`)
//! and PNG output of UV maps.
//!
//! Orthographic, z-buffered, smooth (Phong-interpolated) normals with two lights. Not a
//! renderer for evaluation: it exists so that a person can see what the model makes.

use std::path::Path;

use glam::DVec3;
use image::{Rgb, RgbImage};

use crate::error::{Error, Result};
use crate::io::write_atomic;

/// Where the camera looks from: `forward` points into the scene, `up` is the image's up.
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub forward: DVec3,
    pub up: DVec3,
}

impl View {
    /// Named views of the template frame (palm toward −x, fingers toward −y, thumb toward −z):
    /// `palm`, `back`, `thumb` (the thumb side), `little`, `top` (looking down the fingers).
    pub fn named(name: &str) -> Result<Self> {
        let v = |f: DVec3, u: DVec3| Self { forward: f, up: u };
        Ok(match name {
            "palm" => v(DVec3::X, DVec3::NEG_Y),
            "back" => v(DVec3::NEG_X, DVec3::NEG_Y),
            "thumb" => v(DVec3::Z, DVec3::NEG_Y),
            "little" => v(DVec3::NEG_Z, DVec3::NEG_Y),
            "top" => v(DVec3::Y, DVec3::NEG_X),
            "oblique" => v(DVec3::new(0.75, 0.0, 0.66).normalize(), DVec3::NEG_Y),
            other => {
                return Err(Error::InvalidArgument(format!(
                    "view '{other}': palm, back, thumb, little, top or oblique"
                )))
            }
        })
    }

    fn basis(&self) -> (DVec3, DVec3, DVec3) {
        let f = self.forward.normalize();
        let r = f.cross(self.up).normalize();
        let u = r.cross(f);
        (r, u, f)
    }
}

/// Something to draw: a mesh with optional per-vertex colours.
pub struct Drawable<'a> {
    pub positions: &'a [[f32; 3]],
    pub faces: &'a [[u32; 3]],
    /// Per-vertex colours (linear 0..1); skin tone when `None`.
    pub colours: Option<&'a [[f32; 3]]>,
}

/// Renders `mesh` seen from `view` into `width × height`, fitted with a margin, plus `points`
/// (drawn on top as dots) and `lines` between points.
pub fn render(
    mesh: &Drawable,
    view: &View,
    width: u32,
    height: u32,
    points: &[([f32; 3], [u8; 3])],
    lines: &[([f32; 3], [f32; 3], [u8; 3])],
) -> RgbImage {
    let (r, u, f) = view.basis();
    let p = |x: [f32; 3]| DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64);
    let proj: Vec<DVec3> = mesh
        .positions
        .iter()
        .map(|&x| {
            let q = p(x);
            DVec3::new(q.dot(r), q.dot(u), q.dot(f))
        })
        .collect();
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for q in &proj {
        lo = lo.min(*q);
        hi = hi.max(*q);
    }
    let margin = 0.06;
    let span = (hi - lo).truncate();
    let scale = ((width as f64) * (1.0 - 2.0 * margin) / span.x.max(1e-9))
        .min((height as f64) * (1.0 - 2.0 * margin) / span.y.max(1e-9));
    let centre = (lo + hi) * 0.5;
    let to_px = |q: DVec3| {
        DVec3::new(
            width as f64 * 0.5 + (q.x - centre.x) * scale,
            height as f64 * 0.5 - (q.y - centre.y) * scale,
            q.z,
        )
    };
    let screen: Vec<DVec3> = proj.iter().map(|&q| to_px(q)).collect();
    // Smooth vertex normals (area-weighted) in view space.
    // (world-space cross products: the view basis (r, u, f) is left-handed).
    let mut normals = vec![DVec3::ZERO; proj.len()];
    for t in mesh.faces {
        let [a, b, c] = [t[0], t[1], t[2]].map(|i| p(mesh.positions[i as usize]));
        let n = (b - a).cross(c - a);
        for &i in t {
            normals[i as usize] += n;
        }
    }
    for n in &mut normals {
        *n = DVec3::new(n.dot(r), n.dot(u), n.dot(f));
    }
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let mut depth = vec![f64::INFINITY; (width * height) as usize];
    let skin = [0.93f64, 0.76, 0.64];
    let light1 = DVec3::new(-0.4, 0.5, -1.0).normalize();
    let light2 = DVec3::new(0.6, -0.2, -0.6).normalize();
    for t in mesh.faces {
        let idx = [t[0] as usize, t[1] as usize, t[2] as usize];
        let [a, b, c] = idx.map(|i| screen[i]);
        let area = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a.x.min(b.x).min(c.x).floor().max(0.0) as i64;
        let x1 = a.x.max(b.x).max(c.x).ceil().min(width as f64 - 1.0) as i64;
        let y0 = a.y.min(b.y).min(c.y).floor().max(0.0) as i64;
        let y1 = a.y.max(b.y).max(c.y).ceil().min(height as f64 - 1.0) as i64;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((b.x - px) * (c.y - py) - (c.x - px) * (b.y - py)) / area;
                let w1 = ((c.x - px) * (a.y - py) - (a.x - px) * (c.y - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.z + w1 * b.z + w2 * c.z;
                let k = (y as u32 * width + x as u32) as usize;
                if z >= depth[k] {
                    continue;
                }
                depth[k] = z;
                let n = (normals[idx[0]] * w0 + normals[idx[1]] * w1 + normals[idx[2]] * w2)
                    .normalize_or_zero();
                // Normals facing the camera have negative z (forward is +z in view space).
                let facing = -n.z;
                let base = match mesh.colours {
                    Some(cols) => {
                        let c = |i: usize| {
                            DVec3::new(cols[i][0] as f64, cols[i][1] as f64, cols[i][2] as f64)
                        };
                        let v = c(idx[0]) * w0 + c(idx[1]) * w1 + c(idx[2]) * w2;
                        [v.x, v.y, v.z]
                    }
                    None => skin,
                };
                let shade = if facing < 0.0 {
                    0.25
                } else {
                    // Lights are directions toward the light; the camera is toward −z.
                    let d1 = n.dot(light1).max(0.0);
                    let d2 = n.dot(light2).max(0.0);
                    let spec = n.dot((light1 + DVec3::NEG_Z).normalize()).max(0.0).powi(24);
                    (0.22 + 0.62 * d1 + 0.25 * d2 + 0.12 * spec).min(1.15)
                };
                let px = base.map(|c| ((c * shade).clamp(0.0, 1.0) * 255.0).round() as u8);
                img.put_pixel(x as u32, y as u32, Rgb(px));
            }
        }
    }
    let to_screen = |x: [f32; 3]| {
        let q = p(x);
        to_px(DVec3::new(q.dot(r), q.dot(u), q.dot(f)))
    };
    for (a, b, col) in lines {
        let (a, b) = (to_screen(*a), to_screen(*b));
        let steps = ((b - a).truncate().length().ceil() as usize).max(1);
        for s in 0..=steps {
            let q = a + (b - a) * (s as f64 / steps as f64);
            dot(&mut img, q.x, q.y, 1.2, *col);
        }
    }
    for (x, col) in points {
        let q = to_screen(*x);
        dot(&mut img, q.x, q.y, 3.5, [255, 255, 255]);
        dot(&mut img, q.x, q.y, 2.5, *col);
    }
    img
}

fn dot(img: &mut RgbImage, cx: f64, cy: f64, radius: f64, col: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let r = radius.ceil() as i64;
    for y in (cy as i64 - r)..=(cy as i64 + r) {
        for x in (cx as i64 - r)..=(cx as i64 + r) {
            if x < 0 || y < 0 || x >= w || y >= h {
                continue;
            }
            let d = (x as f64 + 0.5 - cx).hypot(y as f64 + 0.5 - cy);
            if d <= radius {
                img.put_pixel(x as u32, y as u32, Rgb(col));
            }
        }
    }
}

/// Images side by side (same height assumed; shorter ones are padded with white).
pub fn hstack(images: &[RgbImage]) -> RgbImage {
    let w: u32 = images.iter().map(|i| i.width()).sum();
    let h = images.iter().map(|i| i.height()).max().unwrap_or(1);
    let mut out = RgbImage::from_pixel(w.max(1), h, Rgb([255, 255, 255]));
    let mut x = 0;
    for i in images {
        for (px, py, p) in i.enumerate_pixels() {
            out.put_pixel(x + px, py, *p);
        }
        x += i.width();
    }
    out
}

/// Encodes `img` as PNG and writes it atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| Error::format(path, format!("PNG encoding failed: {e}")))?;
    write_atomic(path, &bytes)
}

/// Colours for the 21 keypoints: wrist grey, then one hue per finger, lighter toward the tip.
pub fn keypoint_colour(k: usize) -> [u8; 3] {
    const FINGER: [[u8; 3]; 5] = [
        [220, 40, 40],
        [230, 160, 20],
        [40, 170, 60],
        [30, 110, 220],
        [160, 50, 200],
    ];
    if k == 0 {
        return [90, 90, 90];
    }
    FINGER[(k - 1) / 4]
}

/// Bones between FreiHAND keypoints (parent, child).
pub const KEYPOINT_BONES: [(usize, usize); 20] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (0, 9),
    (9, 10),
    (10, 11),
    (11, 12),
    (0, 13),
    (13, 14),
    (14, 15),
    (15, 16),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
];
