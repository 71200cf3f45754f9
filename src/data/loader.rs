//! [`Loader`]: shuffled batches of a [`Dataset`] on the GPU, for training and evaluation.
//!
//! A [`Batch`] holds, for N samples at the network's input size S (images are resized, and K
//! with them, when the dataset's size differs):
//! - `image` [N, 3, S, S]: RGB / 255 normalised with ImageNet's mean and std (docs/conventions.md §1);
//! - `mask` / `silhouette` [N, 1, S, S]: 1 where the hand is seen / where it is at all (0 or 1;
//!   masks.png's 255 / ≥ 128), when the dataset has masks;
//! - `uv[l]` [N, 3, R, R] for the four training scales l = 0 … 3, R = S / 2^l: the GT UV position
//!   maps I^0 … I^3, each rasterised at its own resolution on the GPU ([`MeshToUv`]);
//!   `uv_fine` [N, 3, S, S] the fine topology's map (SRNet's target) when the dataset has fine
//!   vertices and the loader a fine template;
//! - `vertices` [N, V, 3] and `joints` [N, 21, 3] in UV-map units (docs/conventions.md §3: x = col / S,
//!   y = row / S, z = 0.5 + (Z − Z_root)·f / (Z_root·S)), the units of E_verts;
//! - `depth` [N, 1, S, S] (metres, 0 off the hand) when asked for and known;
//! - `labels`: the same in metres and the camera, on the host, for metrics.
//!
//! Shapes follow `crate::hand::uv`: vertices [N, V, 3] are `Shape { n: N, c: V, h: 3, w: 1 }`.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::Instant;

use crate::cpu::Rng;
use crate::data::source::SampleSource;
use crate::data::{Dataset, SampleData, IMAGENET_MEAN, IMAGENET_STD};
use crate::error::{Error, Result};
use crate::gpu::{grid_1d, Access, GpuContext, Recorder, Recording, ShaderSpec, Shape, Tensor};
use crate::hand::uv::{map_shape, vertex_shape, DEFAULT_PADDING};
use crate::hand::{CropBox, Intrinsics, MeshToUv, Side, TemplateMesh, UvFrame, UvLayout};

/// Batches decoded ahead on the worker thread unless asked otherwise.
pub const DEFAULT_PREFETCH: usize = 2;

/// How a [`Loader`] serves batches.
#[derive(Clone, Debug)]
pub struct LoaderOptions {
    pub batch: usize,
    /// The network's input size S (a multiple of 8; of 32 for the network).
    pub size: usize,
    /// Shuffle every epoch (from `seed` and the epoch), or keep the dataset's order.
    pub shuffle: bool,
    pub seed: u64,
    /// Leave out the last, smaller batch of an epoch.
    pub drop_last: bool,
    /// Also make depth tensors (when the dataset has depth maps).
    pub depth: bool,
    /// Mirror left hands into right ones (image, masks, depth, K, vertices, joints).
    pub mirror_left: bool,
    /// Batches decoded ahead on a worker thread while the caller uses the current one; 0
    /// decodes each batch in the caller when it is asked for. The batches are the same.
    pub prefetch: usize,
}

impl LoaderOptions {
    pub fn new(batch: usize, size: usize) -> Self {
        Self {
            batch,
            size,
            shuffle: true,
            seed: 0,
            drop_last: true,
            depth: false,
            mirror_left: false,
            prefetch: DEFAULT_PREFETCH,
        }
    }
}

/// Ground truth of a batch on the host (metres, camera frame of the resized image).
#[derive(Clone, Debug)]
pub struct HostLabels {
    pub k: Vec<Intrinsics>,
    pub side: Vec<Side>,
    pub root_depth: Vec<f32>,
    pub joints3d: Vec<Vec<[f32; 3]>>,
    pub vertices: Vec<Vec<[f32; 3]>>,
    pub vertices_fine: Option<Vec<Vec<[f32; 3]>>>,
}

/// Where [`Loader::plan_upload`] puts each batch (shapes for the loader's batch and size).
pub struct UploadTargets<'t> {
    pub image: &'t Tensor,
    /// I^0 … I^3.
    pub uv: &'t [Tensor],
    pub vertices: &'t Tensor,
    /// The fine vertices and the fine UV map (SR stage).
    pub fine: Option<(&'t Tensor, &'t Tensor)>,
}

/// A planned upload: the host data's buffers and the recorded preparation.
pub struct UploadPlan {
    recording: Recording,
    pixels: Tensor,
    vertices: Tensor,
    fine_vertices: Option<Tensor>,
    _scratch: [Tensor; 2],
}

impl UploadPlan {
    /// The preparation (stage `loader`): the written pixels into the normalised image, the
    /// vertices into the UV maps.
    pub fn recording(&self) -> &Recording {
        &self.recording
    }
}

/// One batch on the GPU (see the module documentation).
pub struct Batch {
    pub indices: Vec<usize>,
    pub epoch: u64,
    pub image: Tensor,
    pub mask: Option<Tensor>,
    pub silhouette: Option<Tensor>,
    /// I^0 … I^3.
    pub uv: Vec<Tensor>,
    pub uv_fine: Option<Tensor>,
    pub vertices: Tensor,
    /// The fine topology's vertices [N, V_fine, 3] in UV-map units, with `uv_fine`.
    pub vertices_fine: Option<Tensor>,
    pub joints: Tensor,
    pub depth: Option<Tensor>,
    pub labels: HostLabels,
}

/// A batch decoded on the CPU, waiting for upload.
struct HostBatch {
    indices: Vec<usize>,
    epoch: u64,
    /// RGBA8 per pixel, alpha = mask byte.
    pixels: Vec<u32>,
    has_mask: bool,
    depth: Option<Vec<f32>>,
    uv_vertices: Vec<f32>,
    uv_fine: Option<Vec<f32>>,
    uv_joints: Vec<f32>,
    labels: HostLabels,
    /// Time taken to read (or render) and decode it, ms.
    work_ms: f64,
}

/// Where the loader's time went for the last batch it served, in ms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoadTiming {
    /// The caller waited for the batch to be decoded: the part of the loader on the step's
    /// critical path, besides the upload (about 0 when the worker keeps ahead).
    pub wait_ms: f64,
    /// Reading and decoding it (or rendering it): on the worker thread, overlapping the
    /// caller's work, or, without prefetch, in the caller (then equal to `wait_ms`).
    pub work_ms: f64,
    /// Writing it into the GPU's buffers and submitting its preparation (host side).
    pub upload_ms: f64,
}

/// A sample brought to the network's size (and mirrored when asked).
fn prepare(mut s: SampleData, size: usize, mirror_left: bool) -> Result<SampleData> {
    let from = s.image.width() as usize;
    if from != size {
        let r = size as f64 / from as f64;
        let (w, h) = (size as u32, size as u32);
        s.image = image::imageops::resize(&s.image, w, h, image::imageops::FilterType::Triangle);
        s.mask = s
            .mask
            .map(|m| image::imageops::resize(&m, w, h, image::imageops::FilterType::Nearest));
        s.depth = s.depth.map(|d| {
            (0..size * size)
                .map(|p| {
                    let (x, y) = (p % size, p / size);
                    let sx = (((x as f64 + 0.5) / r) as usize).min(from - 1);
                    let sy = (((y as f64 + 0.5) / r) as usize).min(from - 1);
                    d[sy * from + sx]
                })
                .collect()
        });
        // Pixel centres at integers: u' + 0.5 = (u + 0.5)·r.
        s.k = Intrinsics {
            fx: s.k.fx * r,
            fy: s.k.fy * r,
            cx: (s.k.cx + 0.5) * r - 0.5,
            cy: (s.k.cy + 0.5) * r - 0.5,
        };
    }
    if mirror_left && s.side == Side::Left {
        image::imageops::flip_horizontal_in_place(&mut s.image);
        if let Some(m) = &mut s.mask {
            image::imageops::flip_horizontal_in_place(m);
        }
        if let Some(d) = &mut s.depth {
            for row in d.chunks_exact_mut(size) {
                row.reverse();
            }
        }
        s.k.cx = (size as f64 - 1.0) - s.k.cx;
        let flip = |v: &mut Vec<[f32; 3]>| v.iter_mut().for_each(|p| p[0] = -p[0]);
        flip(&mut s.joints3d);
        flip(&mut s.vertices);
        if let Some(f) = &mut s.vertices_fine {
            flip(f);
        }
        s.side = Side::Right;
    }
    Ok(s)
}

fn decode(
    source: &mut dyn SampleSource,
    indices: Vec<usize>,
    epoch: u64,
    opts: &LoaderOptions,
    fine: bool,
) -> Result<HostBatch> {
    let start = Instant::now();
    let s = opts.size;
    let n = indices.len();
    let mut pixels = Vec::with_capacity(n * s * s);
    let mut depth = opts.depth.then(|| Vec::with_capacity(n * s * s));
    let mut has_mask = true;
    let mut uv_vertices = Vec::new();
    let mut uv_fine = fine.then(Vec::new);
    let mut uv_joints = Vec::new();
    let mut labels = HostLabels {
        k: Vec::new(),
        side: Vec::new(),
        root_depth: Vec::new(),
        joints3d: Vec::new(),
        vertices: Vec::new(),
        vertices_fine: fine.then(Vec::new),
    };
    let samples = source.samples(&indices)?;
    if samples.len() != indices.len() {
        return Err(Error::InvalidArgument(format!(
            "{}: {} samples for {} indices",
            source.name(),
            samples.len(),
            indices.len()
        )));
    }
    for d in samples {
        let d = prepare(d, s, opts.mirror_left)?;
        has_mask &= d.mask.is_some();
        let mask = d.mask.as_ref();
        for (p, px) in d.image.pixels().enumerate() {
            let m = mask.map_or(0, |m| m.as_raw()[p]) as u32;
            pixels.push(px[0] as u32 | (px[1] as u32) << 8 | (px[2] as u32) << 16 | m << 24);
        }
        if let Some(out) = &mut depth {
            match &d.depth {
                Some(z) => out.extend_from_slice(z),
                None => out.extend(std::iter::repeat_n(0.0, s * s)),
            }
        }
        let root = d.joints3d[0][2] as f64;
        let frame = UvFrame {
            intrinsics: d.k,
            crop: CropBox {
                x0: 0.0,
                y0: 0.0,
                size: s as f64,
            },
            root_depth: root,
        };
        uv_vertices.extend(frame.to_uv_values(&d.vertices)?.iter().flatten());
        uv_joints.extend(frame.to_uv_values(&d.joints3d)?.iter().flatten());
        if let (Some(out), Some(f)) = (&mut uv_fine, &d.vertices_fine) {
            out.extend(frame.to_uv_values(f)?.iter().flatten());
        }
        labels.k.push(d.k);
        labels.side.push(d.side);
        labels.root_depth.push(root as f32);
        if let (Some(out), Some(f)) = (&mut labels.vertices_fine, d.vertices_fine) {
            out.push(f);
        }
        labels.joints3d.push(d.joints3d);
        labels.vertices.push(d.vertices);
    }
    Ok(HostBatch {
        indices,
        epoch,
        pixels,
        has_mask,
        depth,
        uv_vertices,
        uv_fine,
        uv_joints,
        labels,
        work_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

/// A batch to decode: its indices and epoch.
type Job = (Vec<usize>, u64);

/// The text of a caught panic.
fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// Decodes jobs in order until the loader hangs up; a panic comes back as an error and ends it.
fn work(
    mut source: Box<dyn SampleSource>,
    jobs: Receiver<Job>,
    results: Sender<Result<HostBatch>>,
    opts: LoaderOptions,
    fine: bool,
) {
    let name = source.name();
    for (indices, epoch) in jobs {
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            decode(source.as_mut(), indices, epoch, &opts, fine)
        }));
        let (r, stop) = match r {
            Ok(r) => (r, false),
            Err(p) => (
                Err(Error::InvalidArgument(format!(
                    "the loader's worker panicked reading {name}: {}",
                    panic_text(p.as_ref())
                ))),
                true,
            ),
        };
        if results.send(r).is_err() || stop {
            break;
        }
    }
}

/// The batches' order: which indices each batch holds, epoch after epoch.
struct Schedule {
    len: usize,
    streams: bool,
    shuffle: bool,
    seed: u64,
    batch: usize,
    drop_last: bool,
    order: Vec<usize>,
    position: usize,
    epoch: u64,
    /// Batches handed out so far.
    issued: u64,
}

impl Schedule {
    fn batches_per_epoch(&self) -> usize {
        let (n, b) = (self.len, self.batch);
        if self.drop_last {
            (n / b).max(1)
        } else {
            n.div_ceil(b)
        }
    }

    /// The order of the current epoch: a reshuffle of the dataset, or a generator's next
    /// indices.
    fn start_epoch(&mut self) {
        let n = self.len;
        if self.streams {
            let first = (self.epoch as usize).saturating_mul(n);
            self.order = (0..n).map(|i| first.saturating_add(i)).collect();
        } else {
            self.order = (0..n).collect();
            if self.shuffle {
                let mut rng = Rng::new(crate::cpu::mix64(self.seed) ^ self.epoch);
                for i in (1..self.order.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    self.order.swap(i, j);
                }
            }
        }
        self.position = 0;
    }

    /// The indices of the next batch, moving to a new epoch when this one is done.
    fn next(&mut self) -> Job {
        let (n, b) = (self.order.len(), self.batch);
        let left = n - self.position;
        if left == 0 || (self.drop_last && left < b && n >= b) {
            self.epoch += 1;
            self.start_epoch();
        }
        let take = b.min(self.order.len() - self.position);
        let idx = self.order[self.position..self.position + take].to_vec();
        self.position += take;
        self.issued += 1;
        (idx, self.epoch)
    }

    /// As if `batches` batches had been handed out.
    fn skip(&mut self, batches: u64) {
        let per_epoch = self.batches_per_epoch() as u64;
        self.epoch = batches / per_epoch;
        self.start_epoch();
        self.position = ((batches % per_epoch) as usize) * self.batch;
    }
}

/// The worker thread, `depth` batches ahead.
struct Worker {
    requests: Option<Sender<Job>>,
    results: Option<Receiver<Result<HostBatch>>>,
    in_flight: usize,
    depth: usize,
    thread: Option<std::thread::JoinHandle<()>>,
    name: String,
}

impl Worker {
    /// Tops the queue up to `depth` requests.
    fn fill(&mut self, schedule: &mut Schedule) -> Result<()> {
        while self.in_flight < self.depth {
            let sent = match &self.requests {
                Some(r) => r.send(schedule.next()).is_ok(),
                None => false,
            };
            if !sent {
                return Err(self.stopped());
            }
            self.in_flight += 1;
        }
        Ok(())
    }

    fn receive(&mut self) -> Result<HostBatch> {
        let got = self.results.as_ref().map(|r| r.recv());
        match got {
            Some(Ok(r)) => {
                self.in_flight -= 1;
                r
            }
            _ => Err(self.stopped()),
        }
    }

    /// Why the worker is gone: its panic, when it panicked outside a batch, or that it stopped.
    fn stopped(&mut self) -> Error {
        self.requests = None;
        if let Some(Err(p)) = self.thread.take().map(|t| t.join()) {
            return Error::InvalidArgument(format!(
                "the loader's worker panicked: {}",
                panic_text(p.as_ref())
            ));
        }
        Error::InvalidArgument(format!(
            "the loader's worker for {} has stopped (after an earlier error)",
            self.name
        ))
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Hang up both ways: the worker stops after the batch it is on (its send fails).
        self.requests = None;
        self.results = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Who decodes the batches.
enum Feed {
    /// The caller, when asked (no prefetch).
    Inline(Box<dyn SampleSource>),
    Worker(Worker),
}

crate::uniform_struct! {
    struct NormalizeParams {
        len: u32,
        row: u32,
        plane: u32,
        pad: u32,
        mean: [f32; 4],
        inv_std: [f32; 4],
    }
}

/// Serves batches of a [`Dataset`] (or any [`SampleSource`]) on the GPU, decoding the next
/// batches on a worker thread while the current one is used.
pub struct Loader {
    pub options: LoaderOptions,
    source_name: String,
    vertex_count: usize,
    fine_count: Option<usize>,
    to_uv: Vec<MeshToUv>,
    to_uv_fine: Option<MeshToUv>,
    uv_masks: Vec<Tensor>,
    uv_mask_fine: Option<Tensor>,
    schedule: Schedule,
    feed: Feed,
    timing: LoadTiming,
}

impl Loader {
    /// A loader for `dataset` whose vertices have `template`'s topology; `fine` is the fine
    /// topology (for `uv_fine`, used when the dataset has fine vertices).
    pub fn new(
        ctx: &GpuContext,
        dataset: Arc<Dataset>,
        template: &TemplateMesh,
        fine: Option<&TemplateMesh>,
        options: LoaderOptions,
    ) -> Result<Self> {
        Self::from_source(ctx, Box::new(dataset), template, fine, options)
    }

    /// A loader for any [`SampleSource`] (see [`Loader::new`]).
    pub fn from_source(
        ctx: &GpuContext,
        mut source: Box<dyn SampleSource>,
        template: &TemplateMesh,
        fine: Option<&TemplateMesh>,
        options: LoaderOptions,
    ) -> Result<Self> {
        let s = options.size;
        if s < 16 || s % 8 != 0 || options.batch == 0 {
            return Err(Error::InvalidArgument(format!(
                "loader: size {s} must be a multiple of 8 (≥ 16), batch {} positive",
                options.batch
            )));
        }
        let source_name = source.name();
        if source.is_empty() {
            return Err(Error::InvalidArgument(format!(
                "loader: {source_name} holds no samples"
            )));
        }
        let (vertices, fine_vertices) = source.vertex_counts()?;
        if vertices != template.vertex_count() {
            return Err(Error::InvalidArgument(format!(
                "{source_name}: samples have {vertices} vertices, the template {} (give the UV template of the dataset's topology)",
                template.vertex_count()
            )));
        }
        let fine = match (fine, fine_vertices) {
            (Some(f), Some(v)) if f.vertex_count() == v => Some(f),
            _ => None,
        };
        let mut to_uv = Vec::new();
        let mut uv_masks = Vec::new();
        for l in 0..4 {
            let layout = UvLayout::build(template, s >> l, DEFAULT_PADDING)?;
            to_uv.push(MeshToUv::new(ctx, &layout)?);
            let r = s >> l;
            uv_masks.push(Tensor::from_data(
                ctx,
                Shape::new(1, 1, r, r),
                &layout.mask(),
                "uv mask",
            )?);
        }
        let (to_uv_fine, uv_mask_fine) = match fine {
            Some(f) => {
                let layout = UvLayout::build(f, s, DEFAULT_PADDING)?;
                let mask =
                    Tensor::from_data(ctx, Shape::new(1, 1, s, s), &layout.mask(), "uv mask")?;
                (Some(MeshToUv::new(ctx, &layout)?), Some(mask))
            }
            None => (None, None),
        };
        let mut schedule = Schedule {
            len: source.len(),
            streams: source.streams(),
            shuffle: options.shuffle,
            seed: options.seed,
            batch: options.batch,
            drop_last: options.drop_last,
            order: Vec::new(),
            position: 0,
            epoch: 0,
            issued: 0,
        };
        schedule.start_epoch();
        let feed = if options.prefetch == 0 {
            Feed::Inline(source)
        } else {
            let (req_tx, req_rx) = channel::<Job>();
            let (res_tx, res_rx) = channel();
            let worker_opts = options.clone();
            let with_fine = fine.is_some();
            let thread = std::thread::Builder::new()
                .name("i2uv-loader".into())
                .spawn(move || work(source, req_rx, res_tx, worker_opts, with_fine))
                .map_err(|e| {
                    Error::InvalidArgument(format!("cannot start the loader's worker: {e}"))
                })?;
            Feed::Worker(Worker {
                requests: Some(req_tx),
                results: Some(res_rx),
                in_flight: 0,
                depth: options.prefetch,
                thread: Some(thread),
                name: source_name.clone(),
            })
        };
        Ok(Self {
            options,
            source_name,
            vertex_count: template.vertex_count(),
            fine_count: fine.map(|f| f.vertex_count()),
            to_uv,
            to_uv_fine,
            uv_masks,
            uv_mask_fine,
            schedule,
            feed,
            timing: LoadTiming::default(),
        })
    }

    /// What the samples come from (a directory, `synth:SEED:COUNT`).
    pub fn source_name(&self) -> &str {
        &self.source_name
    }

    /// Where the time went for the last batch served.
    pub fn timing(&self) -> LoadTiming {
        self.timing
    }

    /// The UV mask M [1, 1, R, R] of training scale `level` (0 … 3).
    pub fn uv_mask(&self, level: usize) -> &Tensor {
        &self.uv_masks[level]
    }

    pub fn uv_mask_fine(&self) -> Option<&Tensor> {
        self.uv_mask_fine.as_ref()
    }

    /// Batches per epoch.
    pub fn batches_per_epoch(&self) -> usize {
        self.schedule.batches_per_epoch()
    }

    /// Positions the loader as if `batches` batches had been served since it was created (the
    /// order of every epoch follows from the seed alone): a resumed training run sees exactly
    /// the batches the interrupted one would have. Only before the first `next_batch`.
    pub fn skip_batches(&mut self, batches: u64) -> Result<()> {
        if self.schedule.issued > 0 {
            return Err(Error::InvalidArgument(
                "loader: skip_batches must come before the first batch is requested".into(),
            ));
        }
        self.schedule.skip(batches);
        Ok(())
    }

    /// The next batch (endless: epochs follow each other; see [`Batch::epoch`]).
    pub fn next_batch(&mut self, ctx: &GpuContext) -> Result<Batch> {
        let host = self.receive()?;
        let start = Instant::now();
        let batch = self.upload(ctx, host)?;
        self.timing.upload_ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(batch)
    }

    /// The next host batch: decoded here without prefetch, else from the worker, which is
    /// asked for the next ones at once so that they are decoded while this one is used.
    fn receive(&mut self) -> Result<HostBatch> {
        let start = Instant::now();
        let host = match &mut self.feed {
            Feed::Inline(source) => {
                let (indices, epoch) = self.schedule.next();
                let fine = self.to_uv_fine.is_some();
                decode(source.as_mut(), indices, epoch, &self.options, fine)?
            }
            Feed::Worker(w) => {
                w.fill(&mut self.schedule)?;
                let host = w.receive()?;
                w.fill(&mut self.schedule)?;
                host
            }
        };
        self.timing = LoadTiming {
            wait_ms: start.elapsed().as_secs_f64() * 1e3,
            work_ms: host.work_ms,
            upload_ms: 0.0,
        };
        Ok(host)
    }

    /// Records the batch's preparation on the GPU: the RGBA pixels into the normalised image,
    /// mask and silhouette, and the GT vertices into the UV maps I^0..I^3 (and the fine map).
    #[allow(clippy::too_many_arguments)]
    fn record_upload(
        &self,
        rec: &mut Recorder,
        pixels: &Tensor,
        image: &Tensor,
        mask: &Tensor,
        silhouette: &Tensor,
        vertices: &Tensor,
        uv: &[Tensor],
        fine: Option<(&Tensor, &Tensor)>,
    ) -> Result<()> {
        let s = image.shape();
        let (n, plane) = (s.n, s.plane());
        let len = n * plane;
        let groups = grid_1d(len, 256);
        let params = NormalizeParams {
            len: len as u32,
            row: groups[0] * 256,
            plane: plane as u32,
            pad: 0,
            mean: [IMAGENET_MEAN[0], IMAGENET_MEAN[1], IMAGENET_MEAN[2], 0.0],
            inv_std: [
                1.0 / IMAGENET_STD[0],
                1.0 / IMAGENET_STD[1],
                1.0 / IMAGENET_STD[2],
                0.0,
            ],
        };
        let spec = ShaderSpec::new(
            "synth_normalize.wgsl",
            "normalize",
            &[
                Access::Read,
                Access::ReadWrite,
                Access::ReadWrite,
                Access::ReadWrite,
            ],
        );
        rec.dispatch(&spec, &params, &[pixels, image, mask, silhouette], groups)?;
        for (op, out) in self.to_uv.iter().zip(uv) {
            op.record(rec, vertices, out)?;
        }
        if let (Some(op), Some((v, out))) = (&self.to_uv_fine, fine) {
            op.record(rec, v, out)?;
        }
        Ok(())
    }

    /// Plans uploads of full batches into fixed buffers (a training step's staging): the image,
    /// I^0..I^3 and the vertices (plus the fine map and vertices for the SR stage) are written
    /// by [`Loader::next_batch_into`] in place, with no allocation per batch.
    pub fn plan_upload(&self, ctx: &GpuContext, targets: UploadTargets) -> Result<UploadPlan> {
        let (b, s) = (self.options.batch, self.options.size);
        let expect = |what: &str, t: &Tensor, shape: Shape| -> Result<()> {
            if t.shape() == shape {
                Ok(())
            } else {
                Err(Error::shape(
                    "loader upload",
                    format!("{what} is {}, expected {shape}", t.shape()),
                ))
            }
        };
        expect("image", targets.image, Shape::new(b, 3, s, s))?;
        if targets.uv.len() != 4 {
            return Err(Error::shape(
                "loader upload",
                format!("{} UV maps given, expected I^0..I^3", targets.uv.len()),
            ));
        }
        for (l, t) in targets.uv.iter().enumerate() {
            expect(&format!("I^{l}"), t, map_shape(b, s >> l))?;
        }
        expect(
            "vertices",
            targets.vertices,
            vertex_shape(b, self.vertex_count),
        )?;
        let fine = match (targets.fine, self.fine_count) {
            (Some((v, uv)), Some(count)) => {
                expect("fine vertices", v, vertex_shape(b, count))?;
                expect("fine UV map", uv, map_shape(b, s))?;
                Some((v.clone(), uv.clone()))
            }
            (None, _) => None,
            (Some(_), None) => {
                return Err(Error::InvalidArgument(
                    "loader upload: fine targets given, but the loader has no fine topology".into(),
                ))
            }
        };
        let pixels = Tensor::empty(ctx, Shape::new(b, 1, s, s), "pixels")?;
        let mask = Tensor::empty(ctx, Shape::new(b, 1, s, s), "mask")?;
        let silhouette = Tensor::empty(ctx, Shape::new(b, 1, s, s), "silhouette")?;
        let mut rec = Recorder::new(ctx);
        rec.stage("loader");
        self.record_upload(
            &mut rec,
            &pixels,
            targets.image,
            &mask,
            &silhouette,
            targets.vertices,
            targets.uv,
            fine.as_ref().map(|(v, uv)| (v, uv)),
        )?;
        Ok(UploadPlan {
            recording: rec.finish()?,
            pixels,
            vertices: targets.vertices.clone(),
            fine_vertices: fine.map(|(v, _)| v),
            _scratch: [mask, silhouette],
        })
    }

    /// The next batch, written into `plan`'s buffers (see [`Loader::plan_upload`]); returns the
    /// dataset indices it holds. The preparation is submitted, not waited for: later
    /// submissions see its results.
    pub fn next_batch_into(&mut self, ctx: &GpuContext, plan: &UploadPlan) -> Result<Vec<usize>> {
        let indices = self.write_batch(ctx, plan)?;
        plan.recording.submit(ctx)?;
        Ok(indices)
    }

    /// The next batch's host data written into `plan`'s buffers, its preparation left for the
    /// caller to submit ([`UploadPlan::recording`], e.g. at the head of a training step's
    /// submission). The writes reach the GPU at the next submission, after everything
    /// submitted before: a caller may write batch k + 1 while the submission that reads batch
    /// k runs.
    pub fn write_batch(&mut self, ctx: &GpuContext, plan: &UploadPlan) -> Result<Vec<usize>> {
        let h = self.receive()?;
        let start = Instant::now();
        if h.indices.len() != self.options.batch {
            return Err(Error::InvalidArgument(format!(
                "the loader gave a batch of {}, the plan is for {} (planned uploads need drop_last)",
                h.indices.len(),
                self.options.batch
            )));
        }
        plan.pixels.upload(ctx, bytemuck::cast_slice(&h.pixels))?;
        plan.vertices.upload(ctx, &h.uv_vertices)?;
        match (&plan.fine_vertices, &h.uv_fine) {
            (Some(t), Some(v)) => t.upload(ctx, v)?,
            (Some(_), None) => {
                return Err(Error::InvalidArgument(
                    "the planned upload wants fine vertices, the batch has none".into(),
                ))
            }
            _ => {}
        }
        self.timing.upload_ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(h.indices)
    }

    fn upload(&self, ctx: &GpuContext, h: HostBatch) -> Result<Batch> {
        let n = h.indices.len();
        let s = self.options.size;
        let pixel_bits: &[f32] = bytemuck::cast_slice(&h.pixels);
        let pixels = Tensor::from_data(ctx, Shape::new(n, 1, s, s), pixel_bits, "pixels")?;
        let image = Tensor::empty(ctx, Shape::new(n, 3, s, s), "image")?;
        let mask = Tensor::empty(ctx, Shape::new(n, 1, s, s), "mask")?;
        let silhouette = Tensor::empty(ctx, Shape::new(n, 1, s, s), "silhouette")?;
        let vertices = Tensor::from_data(
            ctx,
            vertex_shape(n, self.vertex_count),
            &h.uv_vertices,
            "gt vertices",
        )?;
        let joints = Tensor::from_data(ctx, vertex_shape(n, 21), &h.uv_joints, "gt joints")?;
        let fine_vertices = match (&h.uv_fine, self.fine_count) {
            (Some(v), Some(vf)) => Some(Tensor::from_data(
                ctx,
                vertex_shape(n, vf),
                v,
                "gt fine vertices",
            )?),
            _ => None,
        };
        let uv = (0..4)
            .map(|l| Tensor::empty(ctx, map_shape(n, s >> l), "gt uv"))
            .collect::<Result<Vec<_>>>()?;
        let uv_fine = match &fine_vertices {
            Some(_) => Some(Tensor::empty(ctx, map_shape(n, s), "gt uv fine")?),
            None => None,
        };
        let mut rec = Recorder::new(ctx);
        self.record_upload(
            &mut rec,
            &pixels,
            &image,
            &mask,
            &silhouette,
            &vertices,
            &uv,
            fine_vertices.as_ref().zip(uv_fine.as_ref()),
        )?;
        rec.run()?;
        let depth = match &h.depth {
            Some(d) => Some(Tensor::from_data(ctx, Shape::new(n, 1, s, s), d, "depth")?),
            None => None,
        };
        Ok(Batch {
            indices: h.indices,
            epoch: h.epoch,
            image,
            mask: h.has_mask.then_some(mask.clone()),
            silhouette: h.has_mask.then_some(silhouette),
            uv,
            uv_fine,
            vertices,
            vertices_fine: fine_vertices,
            joints,
            depth,
            labels: h.labels,
        })
    }
}
