//! Camera effects of real photos applied on the CPU to the read-back picture, after the
//! composite pass's lens blur, grading and sensor noise: motion blur (a hand or camera that
//! moved during the exposure) and JPEG compression (what phones and the web store); then, in a
//! share of the samples, the photo's edge inside the crop ([`PhotoEdge`]). Labels and masks are
//! untouched: they describe the hand at the exposure's middle.

use image::RgbImage;
use serde::Serialize;

use crate::cpu::Rng;
use crate::error::{Error, Result};

/// Share of samples with motion blur, and with JPEG compression.
pub const MOTION_RATE: f64 = 0.25;
pub const JPEG_RATE: f64 = 0.6;

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CameraFx {
    /// Length of the motion streak in output pixels (0: none) and its direction (radians).
    pub motion_px: f32,
    pub motion_angle: f32,
    /// JPEG quality the picture went through (0: none).
    pub jpeg_quality: u8,
}

impl CameraFx {
    /// Effects for an S × S sample: streaks up to 2 % of S, JPEG quality 30–95.
    pub fn sample(rng: &mut Rng, size: usize) -> Self {
        let motion = rng.next_f64() < MOTION_RATE;
        let len = size as f64 * (0.004 + 0.016 * rng.next_f64());
        let angle = std::f64::consts::PI * rng.next_f64();
        let jpeg = rng.next_f64() < JPEG_RATE;
        let quality = 30.0 + 65.0 * rng.next_f64();
        Self {
            motion_px: if motion { len as f32 } else { 0.0 },
            motion_angle: if motion { angle as f32 } else { 0.0 },
            jpeg_quality: if jpeg { quality.round() as u8 } else { 0 },
        }
    }

    pub fn apply(&self, img: RgbImage) -> Result<RgbImage> {
        let img = if self.motion_px > 0.0 {
            motion_blur(&img, self.motion_px, self.motion_angle)
        } else {
            img
        };
        if self.jpeg_quality > 0 {
            jpeg_round_trip(&img, self.jpeg_quality)
        } else {
            Ok(img)
        }
    }
}

/// A linear streak of `length` pixels at `angle`, centred on each pixel: the mean of bilinear
/// taps one pixel apart (or closer) along it, edges clamped.
pub fn motion_blur(img: &RgbImage, length: f32, angle: f32) -> RgbImage {
    let (w, h) = img.dimensions();
    let taps = length.ceil().max(1.0) as usize + 1;
    let (dy, dx) = angle.sin_cos();
    let src = img.as_raw();
    let at = |x: i64, y: i64, c: usize| -> f32 {
        let x = x.clamp(0, w as i64 - 1) as usize;
        let y = y.clamp(0, h as i64 - 1) as usize;
        src[(y * w as usize + x) * 3 + c] as f32
    };
    let mut out = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for k in 0..taps {
                let t = length * (k as f32 / (taps - 1) as f32 - 0.5);
                let (px, py) = (x as f32 + t * dx, y as f32 + t * dy);
                let (x0, y0) = (px.floor(), py.floor());
                let (fx, fy) = (px - x0, py - y0);
                let (x0, y0) = (x0 as i64, y0 as i64);
                for (c, a) in acc.iter_mut().enumerate() {
                    let top = at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx;
                    let bottom = at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx;
                    *a += top * (1.0 - fy) + bottom * fy;
                }
            }
            let px = acc.map(|a| (a / taps as f32).round().clamp(0.0, 255.0) as u8);
            out.put_pixel(x, y, image::Rgb(px));
        }
    }
    out
}

/// The picture encoded as a baseline JPEG of `quality` and decoded again: block artefacts,
/// ringing and colour bleeding.
pub fn jpeg_round_trip(img: &RgbImage, quality: u8) -> Result<RgbImage> {
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality);
    img.write_with_encoder(encoder)
        .map_err(|e| Error::InvalidArgument(format!("JPEG encoding: {e}")))?;
    let back = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        .map_err(|e| Error::InvalidArgument(format!("JPEG decoding: {e}")))?;
    Ok(back.to_rgb8())
}

/// Where a photo ends inside the crop. A box near a photo's border asks `infer` for a crop that
/// runs past the photo, and `infer` fills what lies beyond with zeros; this draws such a crop:
/// one side of it, or two at a corner, black from the crop's border to a depth short of the hand
/// (the forearm may leave the photo, the hand does not). Applied last, after JPEG, as `infer`'s
/// zeros come after the photo's own compression.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PhotoEdge {
    /// Depth of the black band from the crop's left, top, right and bottom borders, in output
    /// pixels (0: none).
    pub margins: [f32; 4],
}

impl PhotoEdge {
    /// With probability `rate`: one side (a corner's two sides in 30 % of them), each black to a
    /// uniform share of its room, the pixels between the crop's border and `hand`, the hand's
    /// box (x0, y0, x1, y1 in output pixels, centres at integers) in the S × S crop.
    pub fn sample(rng: &mut Rng, rate: f64, hand: [f64; 4], size: usize) -> Self {
        let mut edge = Self::default();
        if rate <= 0.0 || rng.next_f64() >= rate {
            return edge;
        }
        let s = size as f64;
        // Room from each border (at −0.5 and S − 0.5) to the hand's box.
        let room = [
            hand[0] + 0.5,
            hand[1] + 0.5,
            s - 0.5 - hand[2],
            s - 0.5 - hand[3],
        ];
        let first = (rng.next_f64() * 4.0) as usize % 4;
        let corner = rng.next_f64() < 0.3;
        let turn = if rng.next_f64() < 0.5 { 1 } else { 3 };
        let (a, b) = (rng.next_f64(), rng.next_f64());
        edge.margins[first] = (a * room[first]).clamp(0.0, s) as f32;
        if corner {
            let second = (first + turn) % 4;
            edge.margins[second] = (b * room[second]).clamp(0.0, s) as f32;
        }
        edge
    }

    pub fn is_none(&self) -> bool {
        self.margins.iter().all(|&m| m <= 0.0)
    }

    /// Each pixel scaled by the share of it that lies inside the photo: black in a band, the
    /// pixel its border crosses in part.
    pub fn apply(&self, img: &mut RgbImage) {
        if self.is_none() {
            return;
        }
        let (w, h) = img.dimensions();
        let [left, top, right, bottom] = self.margins;
        // Pixel x spans [x − 0.5, x + 0.5]; a band of depth m from the border at −0.5 covers
        // min(max(m − x, 0), 1) of it.
        let inside = |x: u32, n: u32, near: f32, far: f32| {
            let x = x as f32;
            let from_far = (n - 1) as f32 - x;
            (1.0 - (near - x).clamp(0.0, 1.0)) * (1.0 - (far - from_far).clamp(0.0, 1.0))
        };
        for y in 0..h {
            let row = inside(y, h, top, bottom);
            for x in 0..w {
                let keep = row * inside(x, w, left, right);
                if keep < 1.0 {
                    let p = img.get_pixel_mut(x, y);
                    p.0 = p.0.map(|c| (c as f32 * keep).round() as u8);
                }
            }
        }
    }
}
