//! The whole-network gradient check: on a tiny configuration, the GPU gradient of the total
//! loss for a sample of the parameters of every layer, against central finite differences of
//! the GPU loss itself (f32, so the tolerance is 1e-2).
//!
//! Which parameters: in each tensor, [`SAMPLE`] entries drawn at random, perturbed together
//! along the signs of their GPU gradients; the check compares the finite difference of the loss
//! with the directional derivative Σ_i |g_i|. A wrong gradient entry (value or sign) changes the
//! difference; one entry at a time would drown in f32 rounding for all but the largest
//! gradients. The ground truth is moved [`TARGET_MARGIN`] away from the predictions first, so
//! the L1 losses have no kink within a step, and the tiny network's heads start small
//! ([`HEAD_SCALE`]) so the affine connection's feedback keeps the forward well conditioned.

use crate::cpu::Rng;
use crate::error::Result;
use crate::gpu::{download_many, GpuContext, Recorder, Shape, Tensor};
use crate::hand::uv::{map_shape, vertex_shape, DEFAULT_PADDING};
use crate::hand::{FineHand, HandModel, MeshToUv, TemplateMesh, UvLayout};
use crate::model::config::{Backbone, ModelConfig};
use crate::model::weights::Weights;
use crate::gradcheck::GradCheckRow;
use crate::train::loss::LossWeights;
use crate::train::net::{Stage, TrainNet};
use crate::train::trainer::{record_affine_step, record_sr_step, StepGraph};

/// Entries of each tensor in the sample.
pub const SAMPLE: usize = 16;
/// Largest finite-difference step, relative to the tensor's largest magnitude.
pub const FD_STEP: f32 = 1e-2;
/// The loss change the step aims at: small enough that the training-mode loss is linear,
/// large enough to stand above the f32 loss's resolution.
pub const LOSS_STEP: f64 = 1e-5;
/// Tolerance of one row of the GPU-vs-GPU-finite-differences check. f32 resolves the
/// training-mode network's loss only so far (median error 1e-2, 90th percentile 5e-2, worst
/// 0.17 measured over the 113 tensors); a missing or doubled gradient path shows as O(1).
pub const NETWORK_TOLERANCE: f64 = 0.25;
/// Bound on the median row error of the check.
pub const NETWORK_MEDIAN_TOLERANCE: f64 = 2e-2;
/// What the f32 loss resolves, in units of its last place: a row whose step moves the loss by
/// less than this many ulps over the step cannot be checked to NETWORK_TOLERANCE, and its bound
/// is widened to the slope error this resolution allows (a tensor with a tiny total gradient,
/// whose step is capped by FD_STEP).
pub const RESOLUTION_ULPS: f64 = 2.0;
/// How far the ground truth sits from the predictions (UV units): beyond what a step moves them.
pub const TARGET_MARGIN: f32 = 0.02;

/// A tiny configuration with the structure of `small` (ResNet-18, every layer present).
pub fn tiny_config(input_size: usize) -> ModelConfig {
    ModelConfig {
        backbone: Backbone::ResNet18,
        backbone_width: 8,
        input_size,
        encoder_widths: [8, 8, 8, 16, 16],
        decoder_widths: [4, 8, 8, 8, 16],
        sr_widths: [8, 4],
        sr_residual: true,
        template: "none".into(),
    }
}

/// Initial weights with non-trivial batch-norm parameters (gamma, beta, running stats drawn).
pub fn tiny_weights(config: &ModelConfig, seed: u64) -> Result<Weights> {
    let mut w = Weights::init(config, seed)?;
    let mut rng = Rng::new(seed ^ 0xb17);
    for (name, p) in w.params.iter_mut() {
        if p.shape.len() == 1 {
            for v in p.data.iter_mut() {
                *v = if name.ends_with("running_var") {
                    rng.uniform(0.5, 1.5)
                } else if name.ends_with(".weight") {
                    rng.uniform(0.6, 1.4)
                } else if name.contains("srnet")
                    || name.contains("lateral")
                    || name.contains("head")
                {
                    // conv biases keep their init
                    *v
                } else {
                    rng.uniform(-0.2, 0.2)
                };
            }
        }
    }
    // Smaller heads keep the predicted maps near 0.5, so that the affine connection's feedback
    // (each level samples features where the previous map points) does not amplify f32
    // rounding: finite differences in f32 need a well-conditioned forward.
    for (name, p) in w.params.iter_mut() {
        if name.starts_with("decoder.head.") && name.ends_with(".weight") {
            for v in p.data.iter_mut() {
                *v *= HEAD_SCALE;
            }
        }
    }
    Ok(w)
}

/// The factor [`tiny_weights`] scales the heads' weights by.
pub const HEAD_SCALE: f32 = 0.1;

/// Ground truth for a check: `n` hands whose vertices are the template's, scaled into the
/// crop and jittered per sample, and their UV maps rasterised at every scale.
pub struct SyntheticTargets {
    pub vertices: Tensor,
    pub maps: Vec<Tensor>,
    pub masks: Vec<Tensor>,
}

pub fn synthetic_targets(
    ctx: &GpuContext,
    mesh: &TemplateMesh,
    n: usize,
    size: usize,
    levels: usize,
    rng: &mut Rng,
) -> Result<SyntheticTargets> {
    let v = mesh.vertex_count();
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let span = (0..3)
        .map(|k| hi[k] - lo[k])
        .fold(0.0f32, f32::max)
        .max(1e-6);
    let mut values = Vec::with_capacity(n * v * 3);
    for _ in 0..n {
        let shift = [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)];
        for p in &mesh.positions {
            let x = 0.2 + 0.6 * (p[0] - lo[0]) / span + shift[0];
            let y = 0.8 - 0.6 * (p[1] - lo[1]) / span + shift[1];
            let z = 0.5 + 0.3 * (p[2] - (lo[2] + hi[2]) / 2.0) / span;
            values.extend([x, y, z]);
        }
    }
    let vertices = Tensor::from_data(ctx, vertex_shape(n, v), &values, "gt vertices")?;
    let mut maps = Vec::new();
    let mut masks = Vec::new();
    let mut rec = Recorder::new(ctx);
    let mut ops = Vec::new();
    for l in 0..levels {
        let r = size >> l;
        let layout = UvLayout::build(mesh, r, DEFAULT_PADDING)?;
        let op = MeshToUv::new(ctx, &layout)?;
        let map = Tensor::empty(ctx, map_shape(n, r), "gt uv")?;
        op.record(&mut rec, &vertices, &map)?;
        masks.push(Tensor::from_data(
            ctx,
            Shape::new(1, 1, r, r),
            &layout.mask(),
            "uv mask",
        )?);
        maps.push(map);
        ops.push(op);
    }
    rec.run()?;
    Ok(SyntheticTargets {
        vertices,
        maps,
        masks,
    })
}

/// Ground truth `margin`…2·`margin` away from `pred` in a checkerboard of signs over (row +
/// column + channel): every |P − G| and every neighbour difference |ΔP − ΔG| stays ≥ margin, so
/// the L1 losses have no kink within reach of a finite-difference step.
pub fn targets_around(pred: &[f32], res: usize, margin: f32, rng: &mut Rng) -> Vec<f32> {
    let plane = res * res;
    pred.iter()
        .enumerate()
        .map(|(o, p)| {
            let (ch, k) = ((o / plane) % 3, o % plane);
            let s = if (k / res + k % res + ch) % 2 == 0 {
                1.0
            } else {
                -1.0
            };
            p - s * (margin + margin * rng.next_f64() as f32)
        })
        .collect()
}

/// GT vertices `margin`…2·`margin` away (random signs) from the vertices sampled from `pred`.
pub fn vertices_around(
    sampler: &crate::hand::UvSampler,
    pred: &[f32],
    n: usize,
    margin: f32,
    rng: &mut Rng,
) -> Result<Vec<f32>> {
    Ok(sampler
        .uv_to_mesh_ref(pred, n)?
        .into_iter()
        .map(|x| {
            let s = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            x + s * (margin + margin * rng.next_f64() as f32)
        })
        .collect())
}

/// Moves the ground truth of `step` (maps `gt`, vertices `gt_vertices`) away from the current
/// predictions, level by level (see [`targets_around`]).
#[allow(clippy::too_many_arguments)]
fn retarget(
    ctx: &GpuContext,
    recording: &crate::gpu::Recording,
    step: &StepGraph,
    mesh: &TemplateMesh,
    gt: &[&Tensor],
    gt_vertices: &Tensor,
    margin: f32,
    rng: &mut Rng,
) -> Result<()> {
    recording.run(ctx)?;
    for (l, target) in gt.iter().enumerate() {
        let pred = step.tape.get(step.outputs[l]).download(ctx)?;
        let sh = target.shape();
        target.upload(ctx, &targets_around(&pred, sh.h, margin, rng))?;
        if l == 0 {
            let sampler = crate::hand::UvSampler::new(mesh, sh.h)?;
            gt_vertices.upload(ctx, &vertices_around(&sampler, &pred, sh.n, margin, rng)?)?;
        }
    }
    Ok(())
}

/// Runs `graph` once and returns the weighted loss.
fn loss_of(ctx: &GpuContext, graph: &crate::gpu::Recording, step: &StepGraph) -> Result<f64> {
    graph.run(ctx)?;
    Ok(step.total(&step.terms.download(ctx)?) as f64)
}

/// Compares GPU parameter gradients with finite differences of the GPU loss, per tensor.
#[allow(clippy::too_many_arguments)]
fn check_stage(
    ctx: &GpuContext,
    net: &TrainNet,
    stage: Stage,
    rec: Recorder,
    step: StepGraph,
    targets: (&TemplateMesh, &[&Tensor], &Tensor),
    rng: &mut Rng,
    rows: &mut Vec<GradCheckRow>,
) -> Result<()> {
    let recording = rec.finish()?;
    let (mesh, gt, gt_vertices) = targets;
    retarget(
        ctx,
        &recording,
        &step,
        mesh,
        gt,
        gt_vertices,
        TARGET_MARGIN,
        rng,
    )?;
    recording.run(ctx)?;
    let params = net.parameters(stage);
    let grads: Vec<&Tensor> = params.iter().map(|(_, _, g)| g).collect();
    let grads = download_many(ctx, &grads)?;
    for ((name, param, _), grad) in params.iter().zip(grads) {
        let values = param.download(ctx)?;
        let scale = values
            .iter()
            .map(|v| v.abs())
            .fold(0.0f32, f32::max)
            .max(0.05);
        // A random sample of the tensor's entries, perturbed together along the signs of their
        // gradients: the directional derivative Σ|g_i| is far above f32's resolution.
        let mut picks: Vec<usize> = Vec::new();
        while picks.len() < SAMPLE.min(grad.len()) {
            let i = (rng.next_u64() % grad.len() as u64) as usize;
            if !picks.contains(&i) {
                picks.push(i);
            }
        }
        let dir: Vec<f32> = picks
            .iter()
            .map(|&i| if grad[i] < 0.0 { -1.0 } else { 1.0 })
            .collect();
        let at = |t: f32| -> Vec<f32> {
            let mut w = values.clone();
            for (&i, d) in picks.iter().zip(&dir) {
                w[i] += t * d;
            }
            w
        };
        let analytic = vec![picks
            .iter()
            .zip(&dir)
            .map(|(&i, d)| (grad[i] * d) as f64)
            .sum::<f64>()];
        // The step moves the loss by about LOSS_STEP (the train-mode loss is linear only over a
        // short range), capped at FD_STEP of the tensor's scale; the slope is the least-squares
        // fit through t = ±h/2, ±h, which averages the f32 loss quantisation.
        let slope = analytic[0].abs().max(1e-12);
        let h = ((LOSS_STEP / slope) as f32).min(FD_STEP * scale);
        let base = loss_of(ctx, &recording, &step)?;
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for k in [-2.0f32, -1.0, 1.0, 2.0] {
            let t = h * k / 2.0;
            param.upload(ctx, &at(t))?;
            pack(ctx, net, stage)?;
            let l = loss_of(ctx, &recording, &step)?;
            num += t as f64 * (l - base);
            den += (t as f64) * (t as f64);
        }
        param.upload(ctx, &values)?;
        let numeric = vec![num / den];
        pack(ctx, net, stage)?;
        // The slope error the loss's f32 resolution allows at this step.
        let resolution = RESOLUTION_ULPS * f32::EPSILON as f64 * base.abs() / h as f64;
        rows.push(GradCheckRow::compare(
            format!("network {} / {name}", stage.name()),
            format!("{} of {}", picks.len(), grad.len()),
            "gpu-vs-fd",
            &analytic,
            &numeric,
            NETWORK_TOLERANCE.max(resolution / slope),
        ));
    }
    Ok(())
}

fn pack(ctx: &GpuContext, net: &TrainNet, stage: Stage) -> Result<()> {
    let mut rec = Recorder::new(ctx);
    net.record_pack(&mut rec, stage)?;
    rec.run()
}

/// The whole-network check on a tiny configuration (S = 64, batch 2), both stages.
pub fn gradcheck(ctx: &GpuContext, rng: &mut Rng) -> Result<Vec<GradCheckRow>> {
    let size = 64;
    let n = 2;
    let config = tiny_config(size);
    let weights = tiny_weights(&config, rng.next_u64())?;
    let net = TrainNet::new(ctx, &weights)?;
    pack(ctx, &net, Stage::Affine)?;
    pack(ctx, &net, Stage::Sr)?;
    let model = HandModel::generic()?;
    let lw = LossWeights {
        uv: 1.0,
        grad: 1.0,
        verts: 1.0,
    };
    let mut rows = Vec::new();

    let gt = synthetic_targets(ctx, &model.template, n, size, 4, rng)?;
    let image = crate::cpu::HostTensor::normal(Shape::new(n, 3, size, size), 1.0, rng);
    let image = Tensor::from_host(ctx, &image, "image")?;
    let masks: Vec<&Tensor> = gt.masks.iter().collect();
    let mut rec = Recorder::new(ctx);
    let step = record_affine_step(
        &mut rec,
        &net,
        &model.template,
        &masks,
        &image,
        &gt.maps,
        &gt.vertices,
        lw,
        crate::ops::batch_norm_train::BnMode::Train,
    )?;
    let gt_maps: Vec<&Tensor> = gt.maps.iter().collect();
    check_stage(
        ctx,
        &net,
        Stage::Affine,
        rec,
        step,
        (&model.template, &gt_maps, &gt.vertices),
        rng,
        &mut rows,
    )?;

    let fine = FineHand::new(&model)?;
    let fine_gt = synthetic_targets(ctx, &fine.mesh, n, size, 1, rng)?;
    // SRNet's input: the fine map, perturbed (a stand-in for a coarse prediction).
    let noisy = fine_gt.maps[0].to_host(ctx)?;
    let data: Vec<f32> = noisy.data.iter().map(|v| v + 0.02 * rng.normal()).collect();
    let input = Tensor::from_data(ctx, noisy.shape, &data, "sr input")?;
    let mut rec = Recorder::new(ctx);
    let step = record_sr_step(
        &mut rec,
        &net,
        &fine.mesh,
        &fine_gt.masks[0],
        &input,
        &fine_gt.maps[0],
        &fine_gt.vertices,
        lw,
    )?;
    check_stage(
        ctx,
        &net,
        Stage::Sr,
        rec,
        step,
        (&fine.mesh, &[&fine_gt.maps[0]], &fine_gt.vertices),
        rng,
        &mut rows,
    )?;
    Ok(rows)
}

/// Batch and size of the committed tiny18 fixture the PyTorch autograd comparison uses.
pub const TORCH_FIXTURE_BATCH: usize = 2;

/// The ground truth for the PyTorch autograd comparison, as named host tensors: GT maps
/// `gt_uv{l}` and masks `mask{l}` (l = 0..3), GT vertices `gt_vertices`, and each level's
/// `uv_to_mesh` as a sparse matrix (`taps{l}_vertex`, `taps{l}_texel`, `taps{l}_weight`); the
/// same for the fine template (`fine_*`), plus SRNet's input `sr_input`. Written by
/// `i2uv gradcheck --write-torch-targets`, read by `python/make_grad_fixture.py`.
pub fn torch_targets(
    ctx: &GpuContext,
    size: usize,
    seed: u64,
) -> Result<Vec<(String, crate::cpu::HostTensor)>> {
    use crate::cpu::HostTensor;
    let mut rng = Rng::new(seed);
    let n = TORCH_FIXTURE_BATCH;
    let model = HandModel::generic()?;
    let fine = FineHand::new(&model)?;
    let mut out = Vec::new();
    let flat = |v: Vec<f32>| HostTensor::new(Shape::new(1, v.len(), 1, 1), v);
    let add_taps = |out: &mut Vec<(String, HostTensor)>,
                    prefix: &str,
                    mesh: &TemplateMesh,
                    r: usize|
     -> Result<()> {
        let sampler = crate::hand::UvSampler::new(mesh, r)?;
        let (mut vi, mut ti, mut wi) = (Vec::new(), Vec::new(), Vec::new());
        for v in 0..sampler.vertex_count {
            for (k, w) in crate::train::loss::taps_f64(&sampler, v) {
                vi.push(v as f32);
                ti.push(k as f32);
                wi.push(w as f32);
            }
        }
        out.push((format!("{prefix}_vertex"), flat(vi)));
        out.push((format!("{prefix}_texel"), flat(ti)));
        out.push((format!("{prefix}_weight"), flat(wi)));
        Ok(())
    };
    let gt = synthetic_targets(ctx, &model.template, n, size, 4, &mut rng)?;
    for l in 0..4 {
        out.push((format!("gt_uv{l}"), gt.maps[l].to_host(ctx)?));
        out.push((format!("mask{l}"), gt.masks[l].to_host(ctx)?));
        add_taps(&mut out, &format!("taps{l}"), &model.template, size >> l)?;
    }
    out.push(("gt_vertices".into(), gt.vertices.to_host(ctx)?));
    let fine_gt = synthetic_targets(ctx, &fine.mesh, n, size, 1, &mut rng)?;
    let fine_map = fine_gt.maps[0].to_host(ctx)?;
    let noisy: Vec<f32> = fine_map
        .data
        .iter()
        .map(|v| v + 0.02 * rng.normal())
        .collect();
    out.push(("sr_input".into(), HostTensor::new(fine_map.shape, noisy)));
    out.push(("fine_gt_uv".into(), fine_map));
    out.push(("fine_mask".into(), fine_gt.masks[0].to_host(ctx)?));
    out.push(("fine_gt_vertices".into(), fine_gt.vertices.to_host(ctx)?));
    add_taps(&mut out, "fine_taps", &fine.mesh, size)?;
    Ok(out)
}
