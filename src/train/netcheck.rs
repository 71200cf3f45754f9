//! The whole-network gradient check: on a tiny configuration, in training mode (batch norm on
//! batch statistics), the GPU step against the same step composed on the CPU in f64
//! ([`crate::model::reference`]: the network's layers and the losses from the ops' f64
//! references, each held to finite differences by its op's own gradient check).
//!
//! Rows, all within one fixed bound, [`NETWORK_TOLERANCE`] on the relative L2 error:
//! - the forward: the loss terms, the total loss and the supervised maps of the GPU step
//!   against those of the f64 forward;
//! - the backward: the GPU gradient of every parameter tensor against the f64 backward
//!   evaluated at the GPU's forward (every tensor of the GPU tape, [`Tape::pinned`]). At the
//!   same point the two differ only by the GPU's f32 rounding: no ReLU, max-pool or sample
//!   position decides differently because the f32 forward landed a hair away from the f64 one
//!   (one flipped ReLU in front of a training-mode batch norm moves every gradient upstream of
//!   it by more than the bound). A missing, doubled or misrouted gradient path shows as O(1).
//!
//! The ground truth is first moved [`TARGET_MARGIN`] away from the predictions, so that no L1
//! residual sits near its kink, and the tiny network's heads start small ([`HEAD_SCALE`]), which
//! keeps the predicted maps, and the positions sampled from them, well conditioned.

use std::collections::BTreeMap;

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::gpu::{download_many, GpuContext, Recorder, Shape, Tensor};
use crate::gradcheck::GradCheckRow;
use crate::hand::uv::{map_shape, vertex_shape, UvSampler, DEFAULT_PADDING};
use crate::hand::{FineHand, HandModel, MeshToUv, TemplateMesh, UvLayout};
use crate::model::config::{Backbone, ModelConfig};
use crate::model::reference::{CpuNet, Tape};
use crate::model::weights::Weights;
use crate::ops::batch_norm_train::BnMode;
use crate::train::loss::{level_loss_ref, LossWeights};
use crate::train::net::{Stage, TrainNet};
use crate::train::trainer::{record_affine_step, record_sr_step, StepGraph};

/// Bound on the relative L2 error of every row: the GPU's f32 gradient against the f64 one.
pub const NETWORK_TOLERANCE: f64 = 1e-3;
/// How far the ground truth sits from the predictions (UV units): far beyond the f32-vs-f64
/// difference of the predictions, so every L1 residual has the same sign on both sides.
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
    // (each level samples features where the previous map points) does not amplify rounding.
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
        .uv_to_mesh_ref(&widen(pred), n)?
        .into_iter()
        .map(|x| {
            let s = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            x as f32 + s * (margin + margin * rng.next_f64() as f32)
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

/// What a stage's loss is computed from, on both sides.
struct Supervision<'a> {
    /// The template whose vertices and UV layout the loss uses.
    mesh: &'a TemplateMesh,
    /// Its keypoint regressor [J, V] (E_joints).
    regressor: &'a [f32],
    /// The stage's input: the image, or SRNet's coarse map.
    input: &'a Tensor,
    /// Ground-truth maps and masks of the supervised levels (finest first).
    gt: Vec<&'a Tensor>,
    masks: Vec<&'a Tensor>,
    gt_vertices: &'a Tensor,
    weights: LossWeights,
}

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// The f64 side of a stage: the loss terms of the f64 forward (four per supervised level), the
/// supervised maps it predicts, and every parameter's gradient, evaluated at the GPU's forward
/// (`gpu_tape`, the values of every tensor of the GPU step's tape; see [`Tape::pinned`]).
struct CpuStep {
    terms: Vec<f64>,
    maps: Vec<f64>,
    grads: BTreeMap<String, Vec<f64>>,
}

fn cpu_step(
    ctx: &GpuContext,
    weights: &Weights,
    stage: Stage,
    sup: &Supervision,
    gpu_tape: Vec<(Shape, Vec<f64>)>,
) -> Result<CpuStep> {
    let mut wanted = vec![sup.input, sup.gt_vertices];
    wanted.extend(&sup.gt);
    wanted.extend(&sup.masks);
    let host = download_many(ctx, &wanted)?;
    let levels = sup.gt.len();
    let (input, gt_vertices) = (widen(&host[0]), widen(&host[1]));
    let (gt, masks) = host[2..].split_at(levels);
    let regressor = widen(sup.regressor);
    let (gt, masks): (Vec<_>, Vec<_>) = (
        gt.iter().map(|g| widen(g)).collect(),
        masks.iter().map(|m| widen(m)).collect(),
    );
    let net = CpuNet::new(weights);
    let gpu_tensors = gpu_tape.len();
    // The same forward twice: in f64 throughout (its loss is compared), and pinned to the GPU's
    // values (its backward is).
    let mut out = CpuStep {
        terms: Vec::new(),
        maps: Vec::new(),
        grads: BTreeMap::new(),
    };
    for (pinned, mut tape) in [
        (false, Tape::new(BnMode::Train)),
        (true, Tape::pinned(BnMode::Train, gpu_tape)),
    ] {
        let x = tape.input(sup.input.shape(), input.clone())?;
        let outputs = match stage {
            Stage::Affine => net.affine(&mut tape, x)?,
            Stage::Sr => vec![net.sr(&mut tape, x)?],
        };
        if outputs.len() < levels || (pinned && tape.len() != gpu_tensors) {
            return Err(Error::InvalidArgument(format!(
                "netcheck: the f64 forward has {} outputs and {} tensors, the GPU's {levels} \
                 supervised levels and {gpu_tensors} tensors",
                outputs.len(),
                tape.len()
            )));
        }
        let mut seeds = Vec::new();
        for l in 0..levels {
            let shape = tape.shape(outputs[l]);
            let sampler = UvSampler::new(sup.mesh, shape.h)?;
            let loss = level_loss_ref(
                &sampler,
                &masks[l],
                sup.weights,
                Some(&regressor),
                tape.data(outputs[l]),
                &gt[l],
                &gt_vertices,
                shape.n,
            )?;
            if pinned {
                seeds.push((outputs[l], loss.grad));
            } else {
                out.terms.extend(loss.terms);
                out.maps.extend_from_slice(tape.data(outputs[l]));
            }
        }
        if pinned {
            let seeds: Vec<_> = seeds.iter().map(|(a, g)| (*a, g.as_slice())).collect();
            out.grads = net.backward(&tape, &seeds)?;
        }
    }
    Ok(out)
}

/// Compares the GPU step's loss terms and parameter gradients with the f64 CPU ones.
#[allow(clippy::too_many_arguments)]
fn check_stage(
    ctx: &GpuContext,
    net: &TrainNet,
    weights: &Weights,
    stage: Stage,
    rec: Recorder,
    step: StepGraph,
    sup: Supervision,
    rng: &mut Rng,
    rows: &mut Vec<GradCheckRow>,
) -> Result<()> {
    let recording = rec.finish()?;
    retarget(
        ctx,
        &recording,
        &step,
        sup.mesh,
        &sup.gt,
        sup.gt_vertices,
        TARGET_MARGIN,
        rng,
    )?;
    recording.run(ctx)?;
    let params = net.parameters(stage);
    let mut wanted: Vec<&Tensor> = params.iter().map(|(_, _, g)| g).collect();
    wanted.push(&step.terms);
    let mut gpu = download_many(ctx, &wanted)?;
    let gpu_terms = gpu.pop().unwrap_or_default();
    let gpu_tape = download_many(ctx, &step.tape.tensors.iter().collect::<Vec<_>>())?;
    let outputs: Vec<&Tensor> = (0..sup.gt.len())
        .map(|l| step.tape.get(step.outputs[l]))
        .collect();
    let gpu_maps: Vec<f64> = download_many(ctx, &outputs)?
        .iter()
        .flat_map(|m| widen(m))
        .collect();
    let gpu_tape = step
        .tape
        .tensors
        .iter()
        .zip(gpu_tape)
        .map(|(t, v)| (t.shape(), widen(&v)))
        .collect();
    let cpu = cpu_step(ctx, weights, stage, &sup, gpu_tape)?;
    let (cpu_terms, cpu_grads) = (&cpu.terms, &cpu.grads);
    let prefix = format!("network {}", stage.name());
    let levels = format!("{} levels", sup.gt.len());
    rows.push(GradCheckRow::compare(
        format!("{prefix} / loss terms"),
        &levels,
        "gpu-vs-cpu",
        &widen(&gpu_terms[..cpu_terms.len().min(gpu_terms.len())]),
        cpu_terms,
        NETWORK_TOLERANCE,
    ));
    rows.push(GradCheckRow::compare(
        format!("{prefix} / supervised maps"),
        &levels,
        "gpu-vs-cpu",
        &gpu_maps,
        &cpu.maps,
        NETWORK_TOLERANCE,
    ));
    let total = |t: &[f64]| -> f64 {
        t.iter()
            .zip(&step.term_weights)
            .map(|(v, &w)| v * w as f64)
            .sum()
    };
    rows.push(GradCheckRow::compare(
        format!("{prefix} / loss"),
        &levels,
        "gpu-vs-cpu",
        &[step.total(&gpu_terms) as f64],
        &[total(cpu_terms)],
        NETWORK_TOLERANCE,
    ));
    for ((name, _, _), grad) in params.iter().zip(&gpu) {
        let shape = weights.get(name)?.shape.clone();
        // A parameter the CPU backward never reached has no gradient there: NaN fails the row.
        let expected = cpu_grads
            .get(name)
            .cloned()
            .unwrap_or_else(|| vec![f64::NAN; grad.len()]);
        rows.push(GradCheckRow::compare(
            format!("{prefix} / {name}"),
            format!("{shape:?}"),
            "gpu-vs-cpu",
            &widen(grad),
            &expected,
            NETWORK_TOLERANCE,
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
    // E_joints is off by default in training; on here, so that the whole step checks it.
    let lw = LossWeights {
        uv: 1.0,
        grad: 1.0,
        verts: 1.0,
        joints: 0.5,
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
        &model.rig.regressor,
        &masks,
        &image,
        &gt.maps,
        &gt.vertices,
        lw,
        BnMode::Train,
    )?;
    let sup = Supervision {
        mesh: &model.template,
        regressor: &model.rig.regressor,
        input: &image,
        gt: gt.maps.iter().collect(),
        masks,
        gt_vertices: &gt.vertices,
        weights: lw,
    };
    check_stage(
        ctx,
        &net,
        &weights,
        Stage::Affine,
        rec,
        step,
        sup,
        rng,
        &mut rows,
    )?;

    let fine = FineHand::new(&model)?;
    let fine_regressor = fine.regressor(&model);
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
        &fine_regressor,
        &fine_gt.masks[0],
        &input,
        &fine_gt.maps[0],
        &fine_gt.vertices,
        lw,
    )?;
    // The SR step drops E_grad (paper §3.3); the CPU side does the same.
    let sup = Supervision {
        mesh: &fine.mesh,
        regressor: &fine_regressor,
        input: &input,
        gt: vec![&fine_gt.maps[0]],
        masks: vec![&fine_gt.masks[0]],
        gt_vertices: &fine_gt.vertices,
        weights: LossWeights { grad: 0.0, ..lw },
    };
    check_stage(
        ctx,
        &net,
        &weights,
        Stage::Sr,
        rec,
        step,
        sup,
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
            for (k, w) in sampler.taps_ref(v) {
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
