//! From photo to hand mesh: the embeddable [`HandReconstructor`] and its outputs.
//!
//! ```no_run
//! use i2uv::infer::preprocess;
//! use i2uv::{Frame, GpuContext, HandReconstructor, Side, Weights};
//! # fn main() -> i2uv::Result<()> {
//! let ctx = GpuContext::new()?;
//! let weights = Weights::load("W.safetensors".as_ref())?;
//! let mut rec = HandReconstructor::builder(&ctx, &weights).build()?;
//! let img = preprocess::load_image("hand.jpg".as_ref())?;
//! let crop = preprocess::crop_for(img.width(), img.height(), None)?;
//! let hands = rec.reconstruct(&[Frame { image: &img, crop, side: Side::Right, camera: None }])?;
//! println!("{:?}", hands[0].joints3d[0]);
//! # Ok(()) }
//! ```
//!
//! Per frame: the photo is uploaded once (packed RGBA8), cropped, resized, mirrored for a left
//! hand and normalised on the GPU; the network runs; the full-resolution UV map I^0 and the SR map
//! are sampled into coarse and fine vertices on the GPU; vertices come back in one readback. All
//! GPU buffers are planned once per batch size and reused from frame to frame. Pipelined mode
//! ([`HandReconstructor::submit`] / [`HandReconstructor::collect`], two batches in flight): the
//! next batch's network runs on the GPU while the host reads back and post-processes the
//! previous one. The pre-processing kernel writes the network's input buffer in place, so nothing
//! but the packed photo goes up and nothing but the vertices comes back.
//!
//! Output units: [`Hand::uv_coarse`] / [`Hand::uv_fine`] are the raw UV values (docs/conventions.md §3:
//! crop-normalised x, y and relative depth), un-mirrored for a left hand. [`Hand::vertices`],
//! [`Hand::vertices_fine`] and [`Hand::joints3d`] are in metres in the camera frame when
//! intrinsics are given; else they are the crop-normalised values. Without a known root depth the
//! wrist depth comes from a hand-size prior: the wrist → middle-finger MCP distance (joints 0 and 9)
//! is taken to be [`HAND_SIZE_PRIOR_M`] metres.

pub mod export;
pub mod filter;
pub mod preprocess;
pub mod tracker;

pub use tracker::{HandTracker, TrackerOptions};

use std::collections::HashMap;

use image::RgbaImage;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::gpu::{download_many, GpuContext, Recorder, Recording, Shape, Tensor};
use crate::hand::skinning::regress_with;
use crate::hand::uv::vertex_shape;
use crate::hand::{CropBox, FineHand, HandModel, Intrinsics, Side, UvFrame, UvSampler, UvToMesh};
use crate::model::{Forward, HandNet, Weights};

/// Wrist → middle-finger MCP distance (metres) assumed for the root depth when it is unknown
/// (an adult hand; FreiHAND's mean is about 9.5 cm).
pub const HAND_SIZE_PRIOR_M: f64 = 0.095;

/// One input: the photo, the square crop of it the network sees, the side, and optionally the
/// camera (intrinsics of `image`, and the wrist depth if known).
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    pub image: &'a RgbaImage,
    pub crop: CropBox,
    pub side: Side,
    pub camera: Option<Camera>,
}

/// The camera of a photo.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// Wrist depth in metres; `None`: from [`HAND_SIZE_PRIOR_M`].
    pub root_depth: Option<f64>,
}

/// One reconstructed hand.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Hand {
    pub side: Side,
    pub crop: CropBox,
    /// Camera-space metres with a camera, else crop-normalised UV values.
    pub vertices: Vec<[f32; 3]>,
    pub vertices_fine: Vec<[f32; 3]>,
    pub joints3d: Vec<[f32; 3]>,
    /// Joints in pixels of the input photo.
    pub joints2d: Vec<[f32; 2]>,
    /// Whether `vertices` etc. are in metres (a camera was given).
    pub metric: bool,
    /// Wrist depth used (metres), with a camera.
    pub root_depth: Option<f64>,
    #[serde(skip)]
    pub uv_coarse: Vec<[f32; 3]>,
    #[serde(skip)]
    pub uv_fine: Vec<[f32; 3]>,
    /// The full-resolution UV map I^0 and the SR map [3, S, S] (mirrored frame), if requested.
    #[serde(skip)]
    pub maps: Option<(Vec<f32>, Vec<f32>)>,
}

/// A batch submitted in pipelined mode, to be [`HandReconstructor::collect`]ed.
#[must_use]
pub struct Ticket {
    key: (usize, usize),
    frames: Vec<(CropBox, Side, Option<Camera>)>,
}

struct Plan {
    forward: Forward,
    prep: Tensor,
    coarse: Tensor,
    fine: Tensor,
    mesh: Recording,
    images: Vec<(Tensor, usize)>,
}

/// The embeddable reconstructor: built once by [`HandReconstructor::builder`], then
/// [`HandReconstructor::reconstruct`] per frame. It holds a clone of the context, so the
/// application keeps using its own.
pub struct HandReconstructor {
    ctx: GpuContext,
    net: HandNet,
    model: HandModel,
    fine: FineHand,
    fine_regressor: Vec<f32>,
    coarse_sampler: UvToMesh,
    fine_sampler: UvToMesh,
    size: usize,
    plans: HashMap<(usize, usize), Plan>,
    in_flight: Vec<(usize, usize)>,
    next_slot: usize,
    keep_maps: bool,
}

/// The options of a [`HandReconstructor`]; [`ReconstructorBuilder::build`] makes it.
pub struct ReconstructorBuilder<'w> {
    ctx: GpuContext,
    weights: &'w Weights,
    model: Option<HandModel>,
    keep_maps: bool,
}

impl ReconstructorBuilder<'_> {
    /// The hand template the weights were trained for; the generic WebXR hand by default.
    pub fn model(mut self, model: HandModel) -> Self {
        self.model = Some(model);
        self
    }

    /// Also return the full-resolution UV map and the SR map of every hand ([`Hand::maps`]).
    pub fn keep_maps(mut self, keep: bool) -> Self {
        self.keep_maps = keep;
        self
    }

    /// Checks that the weights were made for the template (their `template` metadata holds its
    /// UV layout hash, or is `none` for weights not tied to one) and builds everything once.
    pub fn build(self) -> Result<HandReconstructor> {
        let model = match self.model {
            Some(m) => m,
            None => HandModel::generic()?,
        };
        let (ctx, weights) = (&self.ctx, self.weights);
        let hash = model.template.layout_hash();
        let t = &weights.config.template;
        if t != "none" && !t.contains(&hash) {
            return Err(Error::InvalidArgument(format!(
                "the weights were trained for template '{t}', this template's UV layout is {hash}"
            )));
        }
        let size = weights.config.input_size;
        let net = HandNet::new(ctx, weights)?;
        let fine = FineHand::new(&model)?;
        let coarse_sampler = UvToMesh::new(ctx, &UvSampler::new(&model.template, size)?)?;
        let fine_sampler = UvToMesh::new(ctx, &UvSampler::new(&fine.mesh, size)?)?;
        let fine_regressor = fine.regressor(&model);
        Ok(HandReconstructor {
            ctx: self.ctx,
            net,
            model,
            fine,
            fine_regressor,
            coarse_sampler,
            fine_sampler,
            size,
            plans: HashMap::new(),
            in_flight: Vec::new(),
            next_slot: 0,
            keep_maps: self.keep_maps,
        })
    }
}

impl HandReconstructor {
    /// Starts building a reconstructor for `weights` on `ctx` (cloned: contexts share one
    /// device and pipeline cache).
    pub fn builder<'w>(ctx: &GpuContext, weights: &'w Weights) -> ReconstructorBuilder<'w> {
        ReconstructorBuilder {
            ctx: ctx.clone(),
            weights,
            model: None,
            keep_maps: false,
        }
    }

    /// The coarse hand template (its mesh, rig and joint regressor).
    pub fn model(&self) -> &HandModel {
        &self.model
    }

    /// The fine template SRNet's map is sampled on.
    pub fn fine(&self) -> &FineHand {
        &self.fine
    }

    /// The network's input size S: crops are resized to S × S.
    pub fn input_size(&self) -> usize {
        self.size
    }

    /// The context the reconstructor runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    fn plan(&mut self, n: usize, slot: usize) -> Result<&mut Plan> {
        let key = (n, slot);
        if !self.plans.contains_key(&key) {
            let ctx = self.ctx.clone();
            let ctx = &ctx;
            let forward = self.net.plan(ctx, n, false)?;
            // Pre-processing writes straight into the network's input buffer.
            let prep = forward.input.clone();
            let coarse = Tensor::empty(
                ctx,
                vertex_shape(n, self.coarse_sampler.vertex_count),
                "coarse vertices",
            )?;
            let fine = Tensor::empty(
                ctx,
                vertex_shape(n, self.fine_sampler.vertex_count),
                "fine vertices",
            )?;
            let mut rec = Recorder::new(ctx);
            self.coarse_sampler
                .record(&mut rec, &forward.uv[0], &coarse)?;
            self.fine_sampler.record(&mut rec, &forward.sr, &fine)?;
            let mesh = rec.finish()?;
            self.plans.insert(
                key,
                Plan {
                    forward,
                    prep,
                    coarse,
                    fine,
                    mesh,
                    images: Vec::new(),
                },
            );
        }
        self.plans
            .get_mut(&key)
            .ok_or_else(|| Error::InvalidArgument("no plan for this batch".into()))
    }

    /// The network input [N, 3, S, S] for `frames`, made on the GPU (downloaded; for tests).
    pub fn preprocess(&mut self, frames: &[Frame]) -> Result<Vec<f32>> {
        let ctx = self.ctx.clone();
        let plan = self.plan(frames.len(), 0)?;
        prepare(&ctx, plan, frames)?;
        plan.prep.download(&ctx)
    }

    /// Reconstructs every frame (one batch) and waits for the result.
    pub fn reconstruct(&mut self, frames: &[Frame]) -> Result<Vec<Hand>> {
        if frames.is_empty() {
            return Ok(Vec::new());
        }
        let t = self.submit(frames)?;
        self.collect(t)
    }

    /// Pipelined mode: starts a batch on the GPU and returns without reading it back, so the
    /// next batch can be submitted before this one is collected. Two batches may be in flight
    /// (each of the two has its own buffers); [`HandReconstructor::collect`] returns them.
    pub fn submit(&mut self, frames: &[Frame]) -> Result<Ticket> {
        if frames.is_empty() {
            return Err(Error::InvalidArgument("an empty batch".into()));
        }
        let slot = self.next_slot;
        let n = frames.len();
        if self.in_flight.contains(&(n, slot)) {
            return Err(Error::InvalidArgument(
                "two batches of this size are in flight already: collect one first".into(),
            ));
        }
        let ctx = self.ctx.clone();
        let plan = self.plan(n, slot)?;
        prepare(&ctx, plan, frames)?;
        // Queue order makes the forward read the crop the pre-processing just wrote.
        plan.forward.submit_resident(&ctx)?;
        plan.mesh.submit(&ctx)?;
        self.in_flight.push((n, slot));
        self.next_slot = 1 - slot;
        Ok(Ticket {
            key: (n, slot),
            frames: frames.iter().map(|f| (f.crop, f.side, f.camera)).collect(),
        })
    }

    /// Reads back a submitted batch (waits for it) and returns its hands.
    pub fn collect(&mut self, ticket: Ticket) -> Result<Vec<Hand>> {
        let ctx = &self.ctx;
        let s = self.size;
        let keep = self.keep_maps;
        let pos = self
            .in_flight
            .iter()
            .position(|k| *k == ticket.key)
            .ok_or_else(|| Error::InvalidArgument("this batch was collected already".into()))?;
        self.in_flight.remove(pos);
        let plan = self
            .plans
            .get(&ticket.key)
            .ok_or_else(|| Error::InvalidArgument("a ticket of another reconstructor".into()))?;
        let mut wanted: Vec<&Tensor> = vec![&plan.coarse, &plan.fine];
        if keep {
            wanted.push(&plan.forward.uv[0]);
            wanted.push(&plan.forward.sr);
        }
        let data = download_many(ctx, &wanted)?;
        let (vc, vf) = (
            self.coarse_sampler.vertex_count,
            self.fine_sampler.vertex_count,
        );
        let plane = 3 * s * s;
        ticket
            .frames
            .iter()
            .enumerate()
            .map(|(i, &(crop, side, camera))| {
                let coarse = as_points(&data[0][i * vc * 3..(i + 1) * vc * 3]);
                let fine = as_points(&data[1][i * vf * 3..(i + 1) * vf * 3]);
                let maps = keep.then(|| {
                    (
                        data[2][i * plane..(i + 1) * plane].to_vec(),
                        data[3][i * plane..(i + 1) * plane].to_vec(),
                    )
                });
                self.finish(crop, side, camera, coarse, fine, maps)
            })
            .collect()
    }

    /// UV values (network frame) → a [`Hand`].
    pub fn finish(
        &self,
        crop: CropBox,
        side: Side,
        camera: Option<Camera>,
        mut uv_coarse: Vec<[f32; 3]>,
        mut uv_fine: Vec<[f32; 3]>,
        maps: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Result<Hand> {
        if side == Side::Left {
            // Mirrored crop column c_m ↔ c = S − 1 − c_m, so x = (S − 1)/S − x_m.
            let k = (self.size as f32 - 1.0) / self.size as f32;
            for p in uv_coarse.iter_mut().chain(uv_fine.iter_mut()) {
                p[0] = k - p[0];
            }
        }
        let uv_joints = regress_with(&self.model.rig.regressor, &uv_coarse);
        let joints2d = uv_joints
            .iter()
            .map(|j| {
                [
                    (crop.x0 + j[0] as f64 * crop.size) as f32,
                    (crop.y0 + j[1] as f64 * crop.size) as f32,
                ]
            })
            .collect();
        let (vertices, vertices_fine, root_depth) = match camera {
            None => (uv_coarse.clone(), uv_fine.clone(), None),
            Some(cam) => {
                let z = match cam.root_depth {
                    Some(z) => z,
                    None => root_depth_prior(&uv_joints, cam.intrinsics.fx, crop.size)?,
                };
                let frame = UvFrame {
                    intrinsics: cam.intrinsics,
                    crop,
                    root_depth: z,
                };
                (
                    frame.from_uv_values(&uv_coarse)?,
                    frame.from_uv_values(&uv_fine)?,
                    Some(z),
                )
            }
        };
        let joints3d = regress_with(&self.model.rig.regressor, &vertices);
        Ok(Hand {
            side,
            crop,
            vertices,
            vertices_fine,
            joints3d,
            joints2d,
            metric: camera.is_some(),
            root_depth,
            uv_coarse,
            uv_fine,
            maps,
        })
    }

    /// Joints of the fine mesh (the coarse regressor, zero on the new vertices).
    pub fn fine_joints(&self, vertices_fine: &[[f32; 3]]) -> Vec<[f32; 3]> {
        regress_with(&self.fine_regressor, vertices_fine)
    }
}

/// The wrist depth that makes the wrist → middle MCP distance [`HAND_SIZE_PRIOR_M`]: in UV units
/// a length L at depth Z spans L·fx / (Z·size) (docs/conventions.md §3, weak perspective at the root).
pub fn root_depth_prior(uv_joints: &[[f32; 3]], fx: f64, crop_size: f64) -> Result<f64> {
    let (a, b) = (uv_joints[0], uv_joints[9]);
    let l = ((a[0] - b[0]) as f64)
        .hypot((a[1] - b[1]) as f64)
        .hypot((a[2] - b[2]) as f64);
    if l.is_nan() || l <= 1e-6 {
        return Err(Error::InvalidArgument(
            "degenerate prediction: wrist and middle MCP coincide, no root depth".into(),
        ));
    }
    Ok(HAND_SIZE_PRIOR_M * fx / (l * crop_size))
}

fn as_points(d: &[f32]) -> Vec<[f32; 3]> {
    d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn prepare(ctx: &GpuContext, plan: &mut Plan, frames: &[Frame]) -> Result<()> {
    // One packed image buffer per batch item, grown when a larger photo comes.
    while plan.images.len() < frames.len() {
        plan.images
            .push((Tensor::empty(ctx, Shape::flat(1), "photo")?, 1));
    }
    let mut rec = Recorder::new(ctx);
    for (i, f) in frames.iter().enumerate() {
        let (w, h) = (f.image.width(), f.image.height());
        let px = (w as usize) * (h as usize);
        if px == 0 {
            return Err(Error::InvalidArgument("an empty image".into()));
        }
        let packed = preprocess::pack_rgba(f.image);
        let slot = &mut plan.images[i];
        if slot.1 < px {
            slot.0 = Tensor::empty(ctx, Shape::flat(px), "photo")?;
            slot.1 = px;
        }
        ctx.queue
            .write_buffer(slot.0.buffer(), 0, bytemuck::cast_slice(&packed));
        let mirror = f.side == Side::Left;
        preprocess::record_preprocess(
            &mut rec,
            &plan.images[i].0,
            w,
            h,
            &f.crop,
            mirror,
            i,
            &plan.prep,
        )?;
    }
    rec.run()?;
    Ok(())
}
