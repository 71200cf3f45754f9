//! The value convention of UV maps (docs/conventions.md §3): camera-space vertices ↔ UV map values.
//!
//! Camera frame: OpenCV (x right, y down, z forward), metres. Pixel (u, v) = (fx·X/Z + cx,
//! fy·Y/Z + cy) with integer pixel coordinates at pixel centres. The network sees a square crop
//! of side `size` pixels whose top-left corner is (x0, y0), resized to S × S; so in crop pixels
//! col = (u − x0)·S/size, row = (v − y0)·S/size, and the focal length is f = fx·S/size. Values:
//!
//! - channel 0: x = col / S = (u − x0) / size
//! - channel 1: y = row / S = (v − y0) / size
//! - channel 2: z = 0.5 + (Z − Z_root)·f / (Z_root·S) = 0.5 + (Z − Z_root)·fx / (Z_root·size)
//!
//! with Z_root the depth of the wrist (keypoint 0). The inverse needs Z_root (as FreiHAND's
//! evaluation, the root depth / scale is given).

use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// A square crop of the image, resized to the network's S × S input.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CropBox {
    pub x0: f64,
    pub y0: f64,
    pub size: f64,
}

impl CropBox {
    /// The square box around `pixels` (centred on their bounding box), `margin` times larger
    /// than its longer side.
    pub fn around(pixels: &[[f64; 2]], margin: f64) -> Result<Self> {
        if pixels.is_empty() {
            return Err(Error::InvalidArgument("a crop box around no points".into()));
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in pixels {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let size = (hi[0] - lo[0]).max(hi[1] - lo[1]) * margin;
        if !(size > 0.0 && size.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "degenerate crop box of size {size}"
            )));
        }
        Ok(Self {
            x0: 0.5 * (lo[0] + hi[0]) - 0.5 * size,
            y0: 0.5 * (lo[1] + hi[1]) - 0.5 * size,
            size,
        })
    }
}

/// Everything that fixes the UV values of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UvFrame {
    pub intrinsics: Intrinsics,
    pub crop: CropBox,
    /// Depth of the wrist (metres, > 0).
    pub root_depth: f64,
}

impl UvFrame {
    fn check(&self) -> Result<()> {
        if self.root_depth.is_nan()
            || self.root_depth <= 0.0
            || self.crop.size.is_nan()
            || self.crop.size <= 0.0
            || self.intrinsics.fx == 0.0
        {
            return Err(Error::InvalidArgument(format!(
                "UV frame needs root depth > 0, crop size > 0 and fx ≠ 0: {self:?}"
            )));
        }
        Ok(())
    }

    /// Camera-space points → UV values (x, y, z) per point.
    pub fn to_uv_values(&self, points: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        self.check()?;
        let k = &self.intrinsics;
        let c = &self.crop;
        points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
                if z.is_nan() || z <= 0.0 {
                    return Err(Error::InvalidArgument(format!(
                        "point {i} at depth {z} is not in front of the camera"
                    )));
                }
                let u = k.fx * x / z + k.cx;
                let v = k.fy * y / z + k.cy;
                Ok([
                    ((u - c.x0) / c.size) as f32,
                    ((v - c.y0) / c.size) as f32,
                    (0.5 + (z - self.root_depth) * k.fx / (self.root_depth * c.size)) as f32,
                ])
            })
            .collect()
    }

    /// UV values → camera-space points (the inverse of [`UvFrame::to_uv_values`]).
    pub fn from_uv_values(&self, values: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        self.check()?;
        let k = &self.intrinsics;
        let c = &self.crop;
        Ok(values
            .iter()
            .map(|w| {
                let z = self.root_depth + (w[2] as f64 - 0.5) * self.root_depth * c.size / k.fx;
                let u = c.x0 + w[0] as f64 * c.size;
                let v = c.y0 + w[1] as f64 * c.size;
                [
                    ((u - k.cx) * z / k.fx) as f32,
                    ((v - k.cy) * z / k.fy) as f32,
                    z as f32,
                ]
            })
            .collect())
    }
}

/// A rigid placement of the template-frame hand in the camera: `x_cam = R·(x − wrist) + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub rotation: DMat3,
    pub translation: DVec3,
    pub wrist: DVec3,
}

impl Placement {
    /// The hand `distance` metres in front of the camera, palm toward it, fingers up in the
    /// image, turned by `yaw` (about the image's vertical axis) and `roll` (in the image plane).
    pub fn facing_camera(wrist: [f32; 3], distance: f64, yaw: f64, roll: f64) -> Self {
        // Template: palm toward −x, fingers toward −y, thumb toward −z. Camera: palm toward −z,
        // fingers toward −y: x_t → z_c, y_t → y_c, z_t → −x_c.
        let base = DMat3::from_cols(DVec3::Z, DVec3::Y, DVec3::NEG_X);
        let turn = DMat3::from_quat(DQuat::from_rotation_z(roll) * DQuat::from_rotation_y(yaw));
        Self {
            rotation: turn * base,
            // Put the palm centre, not the wrist, near the optical axis.
            translation: DVec3::new(0.0, 0.06, distance),
            wrist: DVec3::new(wrist[0] as f64, wrist[1] as f64, wrist[2] as f64),
        }
    }

    pub fn apply(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points
            .iter()
            .map(|p| {
                let q = self.rotation
                    * (DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - self.wrist)
                    + self.translation;
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect()
    }
}
