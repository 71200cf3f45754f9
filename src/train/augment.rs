//! The paper's training augmentation (§4: "the input image is augmented by scaling, rotation
//! and, color channel permutation"), on the GPU, applied to a [`Batch`](crate::data::Batch)
//! after the loader's crop (crop ratio 3/4, done in `data::loader`).
//!
//! Per sample a random similarity about the crop centre and a random permutation of the RGB
//! channels are drawn ([`Augmenter::draw`]):
//! - scale s uniform in `config.scale`, rotation θ uniform in [−`rotation`, `rotation`];
//! - a permutation uniform over the 6 orders of (R, G, B) when `permute_channels`.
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
//! - then the channels: output channel c holds input channel π(c) in RGB, i.e. the value is
//!   de-normalised with π(c)'s mean/std and re-normalised with c's:
//!   out_c = in_π(c)·std_π(c)/std_c + (mean_π(c) − mean_c)/std_c.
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
//! common FreiHAND training pipelines; channel permutation on.

use crate::cpu::Rng;
use crate::data::{IMAGENET_MEAN, IMAGENET_STD};
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, ShaderSpec, Shape, Tensor};

const SHADER: &str = "augment.wgsl";
const WORKGROUP: u32 = 256;
/// Floats per sample in the coefficient buffer (layout in shaders/augment.wgsl).
const STRIDE: usize = 24;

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
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            scale: (0.9, 1.1),
            rotation: std::f32::consts::FRAC_PI_6,
            permute_channels: true,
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
        }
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
}

impl SampleParams {
    pub const IDENTITY: Self = Self {
        scale: 1.0,
        rotation: 0.0,
        permutation: [0, 1, 2],
    };

    /// Draws one sample's parameters: scale, rotation, then the permutation (when enabled), in
    /// that order from `rng`.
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
        Self {
            scale,
            rotation,
            permutation,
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

    /// (gain, bias) of output channel c: out_c = gain·in_π(c) + bias.
    pub fn channel_affine(&self, c: usize) -> (f64, f64) {
        let p = self.permutation[c];
        if p == c {
            return (1.0, 0.0);
        }
        let (mp, sp) = (IMAGENET_MEAN[p] as f64, IMAGENET_STD[p] as f64);
        let (mc, sc) = (IMAGENET_MEAN[c] as f64, IMAGENET_STD[c] as f64);
        (sp / sc, (mp - mc) / sc)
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
            let (g, h) = self.channel_affine(c);
            k[14 + c] = self.permutation[c] as f32;
            k[17 + c] = g as f32;
            k[20 + c] = h as f32;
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
        permute: u32,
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

    /// Warps the image [n ≤ batch, 3, S, S] (ImageNet-normalised) and permutes its channels.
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
    /// similarity: bilinear, 0 outside, no channel permutation.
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
        permute: bool,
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
            permute: permute as u32,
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

/// CPU reference (f64) of [`Augmenter::record_image`] (`permute = true`, black fill) and
/// [`Augmenter::record_mask`] (`permute = false`, 0 fill) for `x` of shape `shape`
/// [N ≤ params.len(), C, S, S].
pub fn warp_ref(x: &[f64], shape: Shape, params: &[SampleParams], permute: bool) -> Vec<f64> {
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
                for ch in 0..shape.c {
                    let sc = if permute { p.permutation[ch] } else { ch };
                    let fill = if permute { black(sc) } else { 0.0 };
                    let base = (n * shape.c + sc) * plane;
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
                    if permute {
                        let (g, b) = p.channel_affine(ch);
                        v = g * v + b;
                    }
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
