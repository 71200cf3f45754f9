//! The paper's training augmentation (§4: "the input image is augmented by scaling, rotation
//! and, color channel permutation"), on the GPU, applied to a [`Batch`](crate::data::Batch)
//! after the loader's crop (crop ratio 3/4, done in `data::loader`).
//!
//! Per sample a random similarity about the crop centre, a random permutation of the RGB
//! channels and a colour change are drawn ([`Augmenter::draw`]):
//! - scale s uniform in `config.scale`, rotation θ uniform in [−`rotation`, `rotation`];
//! - a permutation uniform over the 6 orders of (R, G, B) when `permute_channels`;
//! - a saturation σ (0 with probability `grayscale`, else uniform in `saturation`) and a
//!   brightness gain β (log-uniform in `brightness`), when either range is not the identity.
//!   Not in the paper: a real photo's colours and exposure differ from a render's far more than
//!   a permutation covers.
//!
//! In position units (docs/conventions.md §3: x = col / S, y = row / S, pixel centres at integer col/row)
//! with centre c = (0.5, 0.5) and R(θ) = [[cos θ, −sin θ], [sin θ, cos θ]]:
//! - positions (UV maps I^0 … I^3, the fine map, vertices, joints): (x, y) ↦ c + s·R(θ)·((x, y) − c),
//!   z ↦ 0.5 + s·(z − 0.5) (relative depth is in the units of x and y, so it scales with them);
//! - the image: output pixel p' samples the input bilinearly at the inverse map
//!   p = C + R(−θ)·(p' − C)/s, C = (S/2, S/2) pixels, so image content moves exactly as the
//!   positions do. Taps outside the crop read **black** (RGB 0, i.e. −mean/std per channel after
//!   normalisation): black, unlike the mean colour, is unchanged by the channel permutation, and
//!   it is what OpenCV's `warpAffine` (used by the usual hand-pose pipelines) fills with;
//! - then the colours, in RGB (de-normalised with ImageNet's mean/std, then re-normalised):
//!   q_c = rgb_π(c) (output channel c holds input channel π(c)), then
//!   out_c = β·(σ·q_c + (1 − σ)·luma(q)) with luma(q) = 0.299 q_0 + 0.587 q_1 + 0.114 q_2: one
//!   3 × 3 matrix and a bias per sample in normalised units ([`SampleParams::colour_affine`]).
//!   Black stays black, so the fill is unchanged by every colour change.
//!
//! UV-map masks do not move (UV space is fixed); image-space masks / silhouettes can be warped
//! with [`Augmenter::record_mask`] (bilinear, 0 outside: the result is soft at the edges). Depth
//! maps are not augmented.
//!
//! θ > 0 turns content from +x towards +y, i.e. clockwise on screen (y points down).
//!
//! The per-sample coefficients are a small storage buffer that [`Augmenter::draw`] (or
//! [`Augmenter::set_params`] / [`Augmenter::set_identity`]) rewrites before each submission, so
//! a training step is recorded once and replayed. With identity parameters every output equals
//! its input bit for bit. Draws depend only on the generator's state: a seed fixes them.
//!
//! Defaults ([`AugmentConfig::default`]; the paper gives no ranges): s ∈ [0.9, 1.1] and
//! |θ| ≤ π/6 (30°) keep a hand framed at crop ratio 3/4 inside the crop, and match the ranges of
//! common FreiHAND training pipelines; channel permutation on; σ ∈ [0.5, 1.3] with 10 % grey,
//! β ∈ [0.75, 1.3].

use crate::cpu::Rng;
use crate::data::{IMAGENET_MEAN, IMAGENET_STD};
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "augment.wgsl";
const WORKGROUP: u32 = 256;
/// Floats per sample in the coefficient buffer (layout in shaders/augment.wgsl).
const STRIDE: usize = 26;
/// Luma weights (Rec. 601) of the saturation change.
pub const LUMA: [f64; 3] = [0.299, 0.587, 0.114];

/// The six orders of three channels, the identity first.
pub const PERMUTATIONS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

/// What [`Augmenter::draw`] draws from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AugmentConfig {
    /// Scale range (lo, hi), 0 < lo ≤ hi; drawn uniformly.
    pub scale: (f32, f32),
    /// Largest |θ| in radians; θ is drawn uniformly in [−rotation, rotation].
    pub rotation: f32,
    /// Draw a random permutation of the RGB channels per sample.
    pub permute_channels: bool,
    /// Saturation range (lo, hi), 0 ≤ lo ≤ hi; drawn uniformly. 0 is grey, (1, 1) no change.
    pub saturation: (f32, f32),
    /// Probability of saturation 0 (a grey picture) instead of a draw from the range.
    pub grayscale: f32,
    /// Brightness gain range (lo, hi), 0 < lo ≤ hi; drawn log-uniformly.
    pub brightness: (f32, f32),
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            scale: (0.9, 1.1),
            rotation: std::f32::consts::FRAC_PI_6,
            permute_channels: true,
            saturation: (0.5, 1.3),
            grayscale: 0.1,
            brightness: (0.75, 1.3),
        }
    }
}

impl AugmentConfig {
    /// No augmentation: every draw is the identity.
    pub fn none() -> Self {
        Self {
            scale: (1.0, 1.0),
            rotation: 0.0,
            permute_channels: false,
            saturation: (1.0, 1.0),
            grayscale: 0.0,
            brightness: (1.0, 1.0),
        }
    }

    /// Whether a colour change (saturation, brightness) is drawn at all.
    pub fn changes_colour(&self) -> bool {
        self.saturation != (1.0, 1.0) || self.grayscale > 0.0 || self.brightness != (1.0, 1.0)
    }

    pub fn validate(&self) -> Result<()> {
        let (lo, hi) = self.scale;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "augmentation scale range ({lo}, {hi}) must satisfy 0 < lo <= hi < inf"
            )));
        }
        if !(self.rotation >= 0.0 && self.rotation <= std::f32::consts::PI) {
            return Err(Error::InvalidArgument(format!(
                "augmentation rotation {} must be in [0, pi]",
                self.rotation
            )));
        }
        let (lo, hi) = self.saturation;
        if !(lo >= 0.0 && lo <= hi && hi.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "augmentation saturation range ({lo}, {hi}) must satisfy 0 <= lo <= hi < inf"
            )));
        }
        if !(0.0..=1.0).contains(&self.grayscale) {
            return Err(Error::InvalidArgument(format!(
                "augmentation grayscale probability {} must be in [0, 1]",
                self.grayscale
            )));
        }
        let (lo, hi) = self.brightness;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "augmentation brightness range ({lo}, {hi}) must satisfy 0 < lo <= hi < inf"
            )));
        }
        Ok(())
    }
}

/// One sample's drawn augmentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleParams {
    pub scale: f64,
    /// Radians.
    pub rotation: f64,
    /// Output channel c holds input channel `permutation[c]`.
    pub permutation: [usize; 3],
    /// σ: 1 keeps the colours, 0 is grey.
    pub saturation: f64,
    /// β: the gain of the RGB values.
    pub brightness: f64,
}

impl SampleParams {
    pub const IDENTITY: Self = Self {
        scale: 1.0,
        rotation: 0.0,
        permutation: [0, 1, 2],
        saturation: 1.0,
        brightness: 1.0,
    };

    /// Draws one sample's parameters: scale, rotation, then the permutation (when enabled), then
    /// saturation and brightness (when [`AugmentConfig::changes_colour`]), in that order from
    /// `rng`.
    pub fn draw(config: &AugmentConfig, rng: &mut Rng) -> Self {
        let (lo, hi) = (config.scale.0 as f64, config.scale.1 as f64);
        let scale = lo + (hi - lo) * rng.next_f64();
        let r = config.rotation as f64;
        let rotation = r * (2.0 * rng.next_f64() - 1.0);
        let permutation = if config.permute_channels {
            PERMUTATIONS[(rng.next_u64() % 6) as usize]
        } else {
            [0, 1, 2]
        };
        let (mut saturation, mut brightness) = (1.0, 1.0);
        if config.changes_colour() {
            let grey = rng.next_f64() < config.grayscale as f64;
            let (lo, hi) = (config.saturation.0 as f64, config.saturation.1 as f64);
            let u = rng.next_f64();
            saturation = if grey { 0.0 } else { lo + (hi - lo) * u };
            let (lo, hi) = (
                (config.brightness.0 as f64).ln(),
                (config.brightness.1 as f64).ln(),
            );
            brightness = (lo + (hi - lo) * rng.next_f64()).exp();
        }
        Self {
            scale,
            rotation,
            permutation,
            saturation,
            brightness,
        }
    }

    fn validate(&self) -> Result<()> {
        let mut seen = [false; 3];
        for &p in &self.permutation {
            if p > 2 || seen[p] {
                return Err(Error::InvalidArgument(format!(
                    "augmentation permutation {:?} is not a permutation of 0, 1, 2",
                    self.permutation
                )));
            }
            seen[p] = true;
        }
        if !(self.scale > 0.0 && self.scale.is_finite() && self.rotation.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "augmentation scale {} / rotation {} must be finite, scale > 0",
                self.scale, self.rotation
            )));
        }
        if !(self.saturation >= 0.0
            && self.saturation.is_finite()
            && self.brightness > 0.0
            && self.brightness.is_finite())
        {
            return Err(Error::InvalidArgument(format!(
                "augmentation saturation {} / brightness {} must be finite, saturation >= 0, brightness > 0",
                self.saturation, self.brightness
            )));
        }
        Ok(())
    }

    /// The forward map in position units: x' = M·x + t (M row-major).
    pub fn forward(&self) -> ([f64; 4], [f64; 2]) {
        let (sin, cos) = self.rotation.sin_cos();
        let m = [
            self.scale * cos,
            -self.scale * sin,
            self.scale * sin,
            self.scale * cos,
        ];
        let t = [
            0.5 - (m[0] * 0.5 + m[1] * 0.5),
            0.5 - (m[2] * 0.5 + m[3] * 0.5),
        ];
        (m, t)
    }

    /// The inverse map in pixels of an S × S image: src = A·dst + b (A row-major).
    pub fn inverse_pixels(&self, size: usize) -> ([f64; 4], [f64; 2]) {
        let (sin, cos) = self.rotation.sin_cos();
        let k = 1.0 / self.scale;
        let a = [k * cos, k * sin, -k * sin, k * cos];
        let c = size as f64 / 2.0;
        let b = [c - (a[0] * c + a[1] * c), c - (a[2] * c + a[3] * c)];
        (a, b)
    }

    /// The colour change in RGB: out = A·rgb, A = β·(σ·I + (1 − σ)·1·lumaᵀ)·P.
    pub fn colour_matrix(&self) -> [[f64; 3]; 3] {
        let (sigma, beta) = (self.saturation, self.brightness);
        let mut a = [[0.0; 3]; 3];
        for (c, row) in a.iter_mut().enumerate() {
            for (j, &w) in LUMA.iter().enumerate() {
                row[self.permutation[j]] += beta * (1.0 - sigma) * w;
            }
            row[self.permutation[c]] += beta * sigma;
        }
        a
    }

    /// (gains, bias) of output channel c in normalised units: out_c = Σ_k gains_k·in_k + bias.
    pub fn colour_affine(&self, c: usize) -> ([f64; 3], f64) {
        let a = self.colour_matrix()[c];
        let mean = IMAGENET_MEAN.map(|m| m as f64);
        let std = IMAGENET_STD.map(|s| s as f64);
        let gains = [0, 1, 2].map(|k| a[k] * std[k] / std[c]);
        let bias = ((0..3).map(|k| a[k] * mean[k]).sum::<f64>() - mean[c]) / std[c];
        (gains, bias)
    }

    fn coefficients(&self, size: usize) -> [f32; STRIDE] {
        let mut k = [0f32; STRIDE];
        let (a, b) = self.inverse_pixels(size);
        let (m, t) = self.forward();
        for j in 0..4 {
            k[j] = a[j] as f32;
            k[6 + j] = m[j] as f32;
        }
        for j in 0..2 {
            k[4 + j] = b[j] as f32;
            k[10 + j] = t[j] as f32;
        }
        k[12] = self.scale as f32;
        k[13] = (0.5 - 0.5 * self.scale) as f32;
        for c in 0..3 {
            let (g, h) = self.colour_affine(c);
            for j in 0..3 {
                k[14 + 3 * c + j] = g[j] as f32;
            }
            k[23 + c] = h as f32;
        }
        k
    }
}

/// The normalised value of black in channel c.
pub fn black(c: usize) -> f64 {
    -(IMAGENET_MEAN[c] as f64) / IMAGENET_STD[c] as f64
}

crate::uniform_struct! {
    struct WarpParams {
        len: u32,
        row: u32,
        h: u32,
        w: u32,
        channels: u32,
        stride: u32,
        colour: u32,
        _pad: u32,
        fill: [f32; 4],
    }
}

crate::uniform_struct! {
    struct PosParams {
        len: u32,
        row: u32,
        points: u32,
        comp_stride: u32,
        point_stride: u32,
        stride: u32,
        _pad: [u32; 2],
    }
}

/// Applies one drawn augmentation per sample to a batch's image, masks and positions.
pub struct Augmenter {
    batch: usize,
    size: usize,
    config: AugmentConfig,
    /// [batch, STRIDE, 1, 1] per-sample coefficients.
    coefficients: Tensor,
}

impl Augmenter {
    /// An augmenter for batches of up to `batch` samples of `size` × `size` images; starts at
    /// identity parameters.
    pub fn new(ctx: &GpuContext, batch: usize, size: usize, config: AugmentConfig) -> Result<Self> {
        config.validate()?;
        if batch == 0 || size == 0 {
            return Err(Error::InvalidArgument(format!(
                "augmenter for batch {batch} of size {size}: both must be positive"
            )));
        }
        let coefficients = Tensor::empty(
            ctx,
            Shape::new(batch, STRIDE, 1, 1),
            "augmentation coefficients",
        )?;
        let a = Self {
            batch,
            size,
            config,
            coefficients,
        };
        a.set_identity(ctx)?;
        Ok(a)
    }

    pub fn config(&self) -> &AugmentConfig {
        &self.config
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// The parameters [`Augmenter::draw`] would draw from `rng` (one per sample of the batch,
    /// sample by sample).
    pub fn draw_params(&self, rng: &mut Rng) -> Vec<SampleParams> {
        (0..self.batch)
            .map(|_| SampleParams::draw(&self.config, rng))
            .collect()
    }

    /// Draws the per-sample parameters from `rng` and uploads them (call before each submission).
    pub fn draw(&self, ctx: &GpuContext, rng: &mut Rng) -> Result<()> {
        let params = self.draw_params(rng);
        self.set_params(ctx, &params)
    }

    /// Sets identity parameters (validation / no augmentation).
    pub fn set_identity(&self, ctx: &GpuContext) -> Result<()> {
        self.set_params(ctx, &vec![SampleParams::IDENTITY; self.batch])
    }

    /// Uploads given parameters, one per sample of the batch.
    pub fn set_params(&self, ctx: &GpuContext, params: &[SampleParams]) -> Result<()> {
        if params.len() != self.batch {
            return Err(Error::InvalidArgument(format!(
                "augmentation: {} sample parameters given for a batch of {}",
                params.len(),
                self.batch
            )));
        }
        let mut data = Vec::with_capacity(self.batch * STRIDE);
        for p in params {
            p.validate()?;
            data.extend_from_slice(&p.coefficients(self.size));
        }
        self.coefficients.upload(ctx, &data)
    }

    fn check_pair(&self, op: &str, src: &Tensor, dst: &Tensor) -> Result<Shape> {
        let (s, d) = (src.shape(), dst.shape());
        if s != d {
            return Err(Error::shape(
                op,
                format!("output {d} should equal the input {s}"),
            ));
        }
        if s.n > self.batch {
            return Err(Error::shape(
                op,
                format!(
                    "input {s} has more samples than the augmenter's {}",
                    self.batch
                ),
            ));
        }
        Ok(s)
    }

    /// Warps the image [n ≤ batch, 3, S, S] (ImageNet-normalised) and changes its colours.
    pub fn record_image(&self, rec: &mut Recorder, src: &Tensor, dst: &Tensor) -> Result<()> {
        let op = "augment image";
        let s = self.check_pair(op, src, dst)?;
        if s.c != 3 || s.h != self.size || s.w != self.size {
            return Err(Error::shape(
                op,
                format!("image {s} should be [N, 3, {0}, {0}]", self.size),
            ));
        }
        let fill = [black(0) as f32, black(1) as f32, black(2) as f32, 0.0];
        self.record_warp(rec, src, dst, true, fill)
    }

    /// Warps image-space maps [n ≤ batch, C ≤ 4, S, S] (masks, silhouettes) with the image's
    /// similarity: bilinear, 0 outside, no colour change.
    pub fn record_mask(&self, rec: &mut Recorder, src: &Tensor, dst: &Tensor) -> Result<()> {
        let op = "augment mask";
        let s = self.check_pair(op, src, dst)?;
        if s.c > 4 || s.h != self.size || s.w != self.size {
            return Err(Error::shape(
                op,
                format!("map {s} should be [N, C <= 4, {0}, {0}]", self.size),
            ));
        }
        self.record_warp(rec, src, dst, false, [0.0; 4])
    }

    fn record_warp(
        &self,
        rec: &mut Recorder,
        src: &Tensor,
        dst: &Tensor,
        colour: bool,
        fill: [f32; 4],
    ) -> Result<()> {
        let s = src.shape();
        let len = s.n * s.h * s.w;
        let groups = grid_1d(len, WORKGROUP);
        let params = WarpParams {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            h: s.h as u32,
            w: s.w as u32,
            channels: s.c as u32,
            stride: STRIDE as u32,
            colour: colour as u32,
            _pad: 0,
            fill,
        };
        let spec = ShaderSpec::new(
            SHADER,
            "warp",
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(&spec, &params, &[&self.coefficients, src, dst], groups)
    }

    /// Transforms positions: UV maps [n ≤ batch, 3, R, R] (any R) and point sets [n ≤ batch, V, 3]
    /// (`Shape { n, c: V, h: 3, w: 1 }`) alike. A shape with h = 3, w = 1 is a point set.
    pub fn record_positions(&self, rec: &mut Recorder, src: &Tensor, dst: &Tensor) -> Result<()> {
        let op = "augment positions";
        let s = self.check_pair(op, src, dst)?;
        let (points, comp_stride, point_stride) = position_layout(s).ok_or_else(|| {
            Error::shape(
                op,
                format!("{s} is neither a UV map [N, 3, R, R] nor a point set [N, V, 3, 1]"),
            )
        })?;
        let len = s.n * points;
        let groups = grid_1d(len, WORKGROUP);
        let params = PosParams {
            len: len as u32,
            row: groups[0] * WORKGROUP,
            points: points as u32,
            comp_stride: comp_stride as u32,
            point_stride: point_stride as u32,
            stride: STRIDE as u32,
            _pad: [0; 2],
        };
        let spec = ShaderSpec::new(
            SHADER,
            "positions",
            &[Access::Read, Access::Read, Access::ReadWrite],
        );
        rec.dispatch(&spec, &params, &[&self.coefficients, src, dst], groups)
    }
}

/// (points per sample, stride between x/y/z, stride between points) of a position tensor.
fn position_layout(s: Shape) -> Option<(usize, usize, usize)> {
    if s.h == 3 && s.w == 1 {
        Some((s.c, 1, 3))
    } else if s.c == 3 {
        Some((s.plane(), s.plane(), 1))
    } else {
        None
    }
}

/// CPU reference (f64) of [`Augmenter::record_image`] (`colour = true`, black fill) and
/// [`Augmenter::record_mask`] (`colour = false`, 0 fill) for `x` of shape `shape`
/// [N ≤ params.len(), C, S, S] (C = 3 with `colour`).
pub fn warp_ref(x: &[f64], shape: Shape, params: &[SampleParams], colour: bool) -> Vec<f64> {
    let (h, w) = (shape.h, shape.w);
    let plane = h * w;
    let mut out = vec![0.0; shape.len()];
    for n in 0..shape.n {
        let p = &params[n];
        // The map in exact terms: src = C + R(−θ)(dst − C)/s (not via the f32 coefficients).
        let (sin, cos) = p.rotation.sin_cos();
        let c = w as f64 / 2.0;
        for oy in 0..h {
            for ox in 0..w {
                let (dx, dy) = (ox as f64 - c, oy as f64 - c);
                let px = c + (cos * dx + sin * dy) / p.scale;
                let py = c + (-sin * dx + cos * dy) / p.scale;
                let (fx, fy) = (px.floor(), py.floor());
                let (wx1, wy1) = (px - fx, py - fy);
                let taps = [
                    (fx, fy, (1.0 - wx1) * (1.0 - wy1)),
                    (fx + 1.0, fy, wx1 * (1.0 - wy1)),
                    (fx, fy + 1.0, (1.0 - wx1) * wy1),
                    (fx + 1.0, fy + 1.0, wx1 * wy1),
                ];
                let sampled: Vec<f64> = (0..shape.c)
                    .map(|ch| {
                        let fill = if colour { black(ch) } else { 0.0 };
                        let base = (n * shape.c + ch) * plane;
                        let mut v = 0.0;
                        for &(tx, ty, wt) in &taps {
                            let inside = tx >= 0.0 && ty >= 0.0 && tx < w as f64 && ty < h as f64;
                            let t = if inside {
                                x[base + ty as usize * w + tx as usize]
                            } else {
                                fill
                            };
                            v += wt * t;
                        }
                        v
                    })
                    .collect();
                for ch in 0..shape.c {
                    let v = if colour {
                        let (g, b) = p.colour_affine(ch);
                        (0..3).map(|k| g[k] * sampled[k]).sum::<f64>() + b
                    } else {
                        sampled[ch]
                    };
                    out[(n * shape.c + ch) * plane + oy * w + ox] = v;
                }
            }
        }
    }
    out
}

/// CPU reference (f64) of [`Augmenter::record_positions`].
pub fn positions_ref(x: &[f64], shape: Shape, params: &[SampleParams]) -> Result<Vec<f64>> {
    let (points, cs, ps) = position_layout(shape).ok_or_else(|| {
        Error::shape(
            "augment positions",
            format!("{shape} is not a position tensor"),
        )
    })?;
    let mut out = x.to_vec();
    for (n, p) in params.iter().enumerate().take(shape.n) {
        let (sin, cos) = p.rotation.sin_cos();
        for k in 0..points {
            let at = n * 3 * points + k * ps;
            let (dx, dy) = (x[at] - 0.5, x[at + cs] - 0.5);
            out[at] = 0.5 + p.scale * (cos * dx - sin * dy);
            out[at + cs] = 0.5 + p.scale * (sin * dx + cos * dy);
            out[at + 2 * cs] = 0.5 + p.scale * (x[at + 2 * cs] - 0.5);
        }
    }
    Ok(out)
}
