//! Pre-processing: reading a photo (any format the `image` crate reads here: PNG and JPEG; RGB,
//! RGBA, grey, 16-bit; EXIF orientation honoured), the hand box → square crop (the hand's larger
//! side 3/4 of the crop, as in training), and the crop / resize / mirror / ImageNet normalisation on
//! the GPU (`shaders/infer_preprocess.wgsl`), with its CPU reference.

use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageReader, RgbaImage};

use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, Recorder, ShaderSpec, Tensor};
use crate::hand::CropBox;

const SHADER: &str = "infer_preprocess.wgsl";
const WORKGROUP: u32 = 256;

/// The hand's larger side over the crop side (the synthetic data's framing).
pub const CROP_RATIO: f64 = 0.75;

pub use crate::data::{IMAGENET_MEAN, IMAGENET_STD};

/// The most memory a photo may decode to (a 100-megapixel 16-bit RGB photo is 600 MiB).
const MAX_DECODED_BYTES: u64 = 1 << 30;

/// Reads an image file as 8-bit RGBA with its EXIF orientation applied. A missing or unreadable
/// file is an error naming the path.
pub fn load_image(path: &Path) -> Result<RgbaImage> {
    let fail = |m: String| Error::format(path, m);
    if !path.exists() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        ));
    }
    let reader = ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| fail(format!("not an image this build reads: {e}")))?;
    let orientation = decoder
        .orientation()
        .map_err(|e| fail(format!("reading the orientation: {e}")))?;
    // The header's dimensions are untrusted: decoding allocates all of them at once.
    let (w, h) = decoder.dimensions();
    if decoder.total_bytes() > MAX_DECODED_BYTES {
        return Err(fail(format!(
            "{w}×{h} pixels would decode to {} MiB, more than the {} MiB a photo may take",
            decoder.total_bytes() >> 20,
            MAX_DECODED_BYTES >> 20
        )));
    }
    let mut img =
        DynamicImage::from_decoder(decoder).map_err(|e| fail(format!("decoding: {e}")))?;
    img.apply_orientation(orientation);
    Ok(img.to_rgba8())
}

/// A hand box in image pixels: top-left corner, width, height.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandBox {
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

impl std::str::FromStr for HandBox {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| Error::InvalidArgument(format!("box '{s}': expected x,y,w,h")))?;
        if v.len() != 4 {
            return Err(Error::InvalidArgument(format!(
                "box '{s}': expected 4 numbers x,y,w,h"
            )));
        }
        Ok(Self {
            x: v[0],
            y: v[1],
            w: v[2],
            h: v[3],
        })
    }
}

/// The square crop for a hand box (centred, side = larger box side / [`CROP_RATIO`]), or for the
/// whole image when no box is given (centred square of the larger image side). A box that is empty
/// or does not overlap the image is an error.
pub fn crop_for(width: u32, height: u32, hand: Option<HandBox>) -> Result<CropBox> {
    let (w, h) = (width as f64, height as f64);
    match hand {
        None => {
            let size = w.max(h);
            Ok(CropBox {
                x0: 0.5 * (w - size),
                y0: 0.5 * (h - size),
                size,
            })
        }
        Some(b) => {
            if !(b.w > 0.0 && b.h > 0.0 && b.w.is_finite() && b.h.is_finite()) {
                return Err(Error::InvalidArgument(format!("box {b:?} is empty")));
            }
            if b.x >= w || b.y >= h || b.x + b.w <= 0.0 || b.y + b.h <= 0.0 {
                return Err(Error::InvalidArgument(format!(
                    "box x={} y={} w={} h={} lies outside the {width}×{height} image",
                    b.x, b.y, b.w, b.h
                )));
            }
            let size = b.w.max(b.h) / CROP_RATIO;
            Ok(CropBox {
                x0: b.x + 0.5 * b.w - 0.5 * size,
                y0: b.y + 0.5 * b.h - 0.5 * size,
                size,
            })
        }
    }
}

/// RGBA8 pixels packed one per u32 (R in the low byte), as the shader reads them, viewed as f32
/// bits for a [`Tensor`].
pub fn pack_rgba(img: &RgbaImage) -> Vec<f32> {
    img.pixels()
        .map(|p| f32::from_bits(u32::from_le_bytes(p.0)))
        .collect()
}

crate::uniform_struct! {
    struct Params {
        len: u32,
        row: u32,
        width: u32,
        height: u32,
        size: u32,
        mirror: u32,
        item: u32,
        _pad: u32,
        x0: f32,
        y0: f32,
        step: f32,
        _pad2: f32,
    }
}

/// Records the pre-processing of batch item `item`: `image` (packed RGBA, `width × height`) →
/// `out` [N, 3, S, S] normalised.
#[allow(clippy::too_many_arguments)]
pub fn record_preprocess(
    rec: &mut Recorder,
    image: &Tensor,
    width: u32,
    height: u32,
    crop: &CropBox,
    mirror: bool,
    item: usize,
    out: &Tensor,
) -> Result<()> {
    let o = out.shape();
    if o.c != 3 || o.h != o.w || item >= o.n || image.shape().len() < (width * height) as usize {
        return Err(Error::shape(
            "preprocess",
            format!(
                "output {o} must be [N, 3, S, S] with item {item} < N, image {} ≥ {width}×{height}",
                image.shape()
            ),
        ));
    }
    let s = o.h;
    let len = s * s;
    let groups = grid_1d(len, WORKGROUP);
    let params = Params {
        len: len as u32,
        row: groups[0] * WORKGROUP,
        width,
        height,
        size: s as u32,
        mirror: mirror as u32,
        item: item as u32,
        _pad: 0,
        x0: crop.x0 as f32,
        y0: crop.y0 as f32,
        step: (crop.size / s as f64) as f32,
        _pad2: 0.0,
    };
    let spec = ShaderSpec::new(SHADER, "preprocess", &[Access::Read, Access::ReadWrite]);
    rec.dispatch(&spec, &params, &[image, out], groups)
}

/// CPU reference of [`record_preprocess`] for one item: [3, S, S].
pub fn preprocess_ref(img: &RgbaImage, crop: &CropBox, mirror: bool, s: usize) -> Vec<f32> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let texel = |x: i64, y: i64| -> [f64; 3] {
        if x < 0 || y < 0 || x >= w || y >= h {
            return [0.0; 3];
        }
        let p = img.get_pixel(x as u32, y as u32).0;
        [
            p[0] as f64 / 255.0,
            p[1] as f64 / 255.0,
            p[2] as f64 / 255.0,
        ]
    };
    let step = (crop.size / s as f64) as f32 as f64;
    let (x0, y0) = (crop.x0 as f32 as f64, crop.y0 as f32 as f64);
    let mut out = vec![0.0f32; 3 * s * s];
    for r in 0..s {
        for c0 in 0..s {
            let c = if mirror { s - 1 - c0 } else { c0 };
            let sx = x0 + c as f64 * step;
            let sy = y0 + r as f64 * step;
            let (fx, fy) = (sx.floor(), sy.floor());
            let (ax, ay) = (sx - fx, sy - fy);
            let (ix, iy) = (fx as i64, fy as i64);
            let t = [
                (texel(ix, iy), (1.0 - ax) * (1.0 - ay)),
                (texel(ix + 1, iy), ax * (1.0 - ay)),
                (texel(ix, iy + 1), (1.0 - ax) * ay),
                (texel(ix + 1, iy + 1), ax * ay),
            ];
            for ch in 0..3 {
                let v: f64 = t.iter().map(|(p, wt)| p[ch] * wt).sum();
                out[ch * s * s + r * s + c0] =
                    ((v - IMAGENET_MEAN[ch] as f64) / IMAGENET_STD[ch] as f64) as f32;
            }
        }
    }
    out
}
