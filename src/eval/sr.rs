//! The SR evaluation of the paper's Table 3 (docs/conventions.md §6): depth maps rendered from the input
//! camera for the coarse mesh, the fine (SRNet) mesh, and the fine mesh sampled back to the coarse
//! topology (its first V_coarse vertices are the coarse ones: the fine topology only adds edge
//! midpoints), compared with the observed depth.
//!
//! - rendering: a z-buffer over triangles, pixel centres at integer coordinates, depth
//!   interpolated perspective-correctly (1/Z linear in the image), nearest surface kept;
//! - pixels: those where all three renderings and the observed depth are valid (> 0);
//! - RMSE in millimetres; PSNR = 10·log10(peak² / MSE) with peak the largest observed depth over
//!   those pixels (the usual depth-map PSNR; see docs/conventions.md §6).

use serde::{Deserialize, Serialize};

use crate::hand::Intrinsics;

/// Depth map (metres, 0 where no triangle covers the pixel centre) of a mesh seen by `k`.
pub fn depth_map(
    vertices: &[[f32; 3]],
    faces: &[[u32; 3]],
    k: &Intrinsics,
    width: usize,
    height: usize,
) -> Vec<f32> {
    let mut depth = vec![f32::INFINITY; width * height];
    let proj: Vec<Option<[f64; 3]>> = vertices
        .iter()
        .map(|p| {
            let z = p[2] as f64;
            (z > 1e-6).then(|| {
                [
                    k.fx * p[0] as f64 / z + k.cx,
                    k.fy * p[1] as f64 / z + k.cy,
                    1.0 / z,
                ]
            })
        })
        .collect();
    for f in faces {
        let (Some(a), Some(b), Some(c)) = (
            proj[f[0] as usize],
            proj[f[1] as usize],
            proj[f[2] as usize],
        ) else {
            continue;
        };
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a[0].min(b[0]).min(c[0]).ceil().max(0.0) as i64;
        let x1 = a[0].max(b[0]).max(c[0]).floor().min(width as f64 - 1.0) as i64;
        let y0 = a[1].min(b[1]).min(c[1]).ceil().max(0.0) as i64;
        let y1 = a[1].max(b[1]).max(c[1]).floor().min(height as f64 - 1.0) as i64;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let w0 = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) / area;
                let w1 = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = 1.0 / (w0 * a[2] + w1 * b[2] + w2 * c[2]);
                let d = &mut depth[y as usize * width + x as usize];
                if (z as f32) < *d {
                    *d = z as f32;
                }
            }
        }
    }
    for d in &mut depth {
        if !d.is_finite() {
            *d = 0.0;
        }
    }
    depth
}

/// RMSE (mm) and PSNR (dB) of one rendering.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct DepthScore {
    pub rmse_mm: f64,
    pub psnr: f64,
}

/// Table 3's three rows for one sample or a dataset.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SrScores {
    pub coarse: DepthScore,
    pub fine: DepthScore,
    pub fine_to_coarse: DepthScore,
    pub pixels: usize,
}

/// Scores three renderings against `observed` over the pixels where all four are valid.
pub fn score(observed: &[f32], renders: [&[f32]; 3]) -> SrScores {
    let valid: Vec<usize> = (0..observed.len())
        .filter(|&i| observed[i] > 0.0 && renders.iter().all(|r| r[i] > 0.0))
        .collect();
    let peak = valid
        .iter()
        .map(|&i| observed[i] as f64)
        .fold(0.0, f64::max);
    let one = |r: &[f32]| {
        if valid.is_empty() {
            return DepthScore {
                rmse_mm: f64::NAN,
                psnr: f64::NAN,
            };
        }
        let mse = valid
            .iter()
            .map(|&i| (r[i] as f64 - observed[i] as f64).powi(2))
            .sum::<f64>()
            / valid.len() as f64;
        DepthScore {
            rmse_mm: mse.sqrt() * 1000.0,
            psnr: 10.0 * (peak * peak / mse).log10(),
        }
    };
    SrScores {
        coarse: one(renders[0]),
        fine: one(renders[1]),
        fine_to_coarse: one(renders[2]),
        pixels: valid.len(),
    }
}

/// Accumulates per-pixel squared errors over a dataset (RMSE over all valid pixels, PSNR of the
/// pooled MSE with the largest peak).
#[derive(Clone, Debug, Default)]
pub struct SrAccumulator {
    sq: [f64; 3],
    pixels: usize,
    peak: f64,
    pub samples: usize,
}

impl SrAccumulator {
    pub fn feed(&mut self, observed: &[f32], renders: [&[f32]; 3]) {
        self.samples += 1;
        for i in 0..observed.len() {
            if observed[i] > 0.0 && renders.iter().all(|r| r[i] > 0.0) {
                self.pixels += 1;
                self.peak = self.peak.max(observed[i] as f64);
                for (s, r) in self.sq.iter_mut().zip(renders) {
                    *s += (r[i] as f64 - observed[i] as f64).powi(2);
                }
            }
        }
    }

    pub fn scores(&self) -> SrScores {
        let one = |sq: f64| {
            let mse = sq / self.pixels.max(1) as f64;
            DepthScore {
                rmse_mm: if self.pixels == 0 {
                    f64::NAN
                } else {
                    mse.sqrt() * 1000.0
                },
                psnr: if self.pixels == 0 {
                    f64::NAN
                } else {
                    10.0 * (self.peak * self.peak / mse).log10()
                },
            }
        };
        SrScores {
            coarse: one(self.sq[0]),
            fine: one(self.sq[1]),
            fine_to_coarse: one(self.sq[2]),
            pixels: self.pixels,
        }
    }
}
