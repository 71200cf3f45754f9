//! The paper's losses on the GPU (train/loss.rs): gradient checks, GPU vs the f64 references in
//! both gradient modes, replay of one recording, SR weights on the fine template, errors.

mod common;

use common::*;
use i2uv::cpu::Rng;
use i2uv::gpu::download_many;
use i2uv::gradcheck::format_table;
use i2uv::hand::uv::{map_shape, vertex_shape, DEFAULT_PADDING};
use i2uv::hand::{FineHand, HandModel, TemplateMesh, UvLayout, UvSampler};
use i2uv::train::loss::{gradcheck, level_loss_ref, LossInputs, LossWeights, UvLoss};
use i2uv::{Recorder, Shape, Tensor};

fn to_f32(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn f64s(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

fn weights(uv: f32, grad: f32, verts: f32, joints: f32) -> LossWeights {
    LossWeights {
        uv,
        grad,
        verts,
        joints,
    }
}

struct Level {
    sampler: UvSampler,
    mask: Vec<f32>,
    mask_t: Tensor,
}

fn level(template: &TemplateMesh, res: usize) -> Level {
    let layout = UvLayout::build(template, res, DEFAULT_PADDING).unwrap();
    let sampler = UvSampler::new(template, res).unwrap();
    let mask = layout.mask();
    let mask_t = Tensor::from_data(ctx(), Shape::new(1, 1, res, res), &mask, "mask").unwrap();
    Level {
        sampler,
        mask,
        mask_t,
    }
}

struct Gpu {
    pred: Tensor,
    gt: Tensor,
    gv: Tensor,
}

fn upload_inputs(inp: &LossInputs, n: usize, res: usize, v: usize) -> Gpu {
    let c = ctx();
    Gpu {
        pred: Tensor::from_data(c, map_shape(n, res), &to_f32(&inp.pred), "pred").unwrap(),
        gt: Tensor::from_data(c, map_shape(n, res), &to_f32(&inp.gt), "gt").unwrap(),
        gv: Tensor::from_data(c, vertex_shape(n, v), &to_f32(&inp.gt_vertices), "gv").unwrap(),
    }
}

#[test]
fn gradcheck_rows_pass() {
    let rows = gradcheck(ctx(), &mut Rng::new(5)).unwrap();
    println!("{}", format_table(&rows));
    assert_eq!(rows.len(), 13);
    for r in &rows {
        assert!(r.passed(), "{r:?}");
    }
}

/// Odd R, batch 2, random λ (E_joints on): overwrite (NaN-poisoned gradient) and accumulate (random preset)
/// against the f64 reference, terms in a non-zero slot with the other slots left alone,
/// bit-identical on a second run.
#[test]
fn gpu_matches_reference_both_modes() {
    let model = HandModel::generic().unwrap();
    let mut rng = Rng::new(21);
    for (res, n) in [(13, 2), (32, 3)] {
        let lv = level(&model.template, res);
        let v = lv.sampler.vertex_count;
        let weights = weights(0.9, 1.7, 2.5, 1.3);
        let regressor = f64s(&model.rig.regressor);
        let inp = LossInputs::random(&lv.sampler, n, 1e-3, &mut rng).unwrap();
        let want = level_loss_ref(
            &lv.sampler,
            &f64s(&lv.mask),
            weights,
            Some(&regressor),
            &inp.pred,
            &inp.gt,
            &inp.gt_vertices,
            n,
        )
        .unwrap();
        let g = upload_inputs(&inp, n, res, v);
        let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, weights, n)
            .unwrap()
            .with_regressor(ctx(), &model.rig.regressor)
            .unwrap();
        assert!(want.terms[3] > 0.0);
        let preset_terms: Vec<f32> = (0..16).map(|i| 100.0 + i as f32).collect();
        for accumulate in [false, true] {
            let preset = random(map_shape(n, res), &mut rng);
            let grad = if accumulate {
                upload(&preset)
            } else {
                poisoned(map_shape(n, res))
            };
            let terms = Tensor::from_data(ctx(), Shape::flat(16), &preset_terms, "terms").unwrap();
            let mut rec = Recorder::new(ctx());
            loss.record(
                &mut rec, &g.pred, &g.gt, &g.gv, &grad, accumulate, &terms, 2,
            )
            .unwrap();
            let recording = rec.finish().unwrap();
            recording.run(ctx()).unwrap();
            let out = download_many(ctx(), &[&grad, &terms]).unwrap();
            let expected: Vec<f32> = want
                .grad
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    (x + if accumulate {
                        preset.data[i] as f64
                    } else {
                        0.0
                    }) as f32
                })
                .collect();
            assert_close(
                &format!("grad R={res} N={n} accumulate={accumulate}"),
                &out[0],
                &expected,
                1e-5,
            );
            assert_close("terms", &out[1][8..12], &to_f32(&want.terms), 1e-5);
            let mut others = out[1].clone();
            others.drain(8..12);
            let mut preset_others = preset_terms.clone();
            preset_others.drain(8..12);
            assert_eq!(others, preset_others, "other slots untouched");
            // Determinism: an overwrite replay gives the same bits.
            if !accumulate {
                recording.run(ctx()).unwrap();
                let again = download_many(ctx(), &[&grad, &terms]).unwrap();
                assert_eq!(
                    again[0].iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    out[0].iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                );
                assert_eq!(
                    again[1].iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    out[1].iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                );
            }
        }
    }
}

/// The trainer records once and uploads new batches into the same buffers.
#[test]
fn one_recording_replays_with_new_data() {
    let model = HandModel::generic().unwrap();
    let (res, n) = (16, 2);
    let lv = level(&model.template, res);
    let v = lv.sampler.vertex_count;
    let mut rng = Rng::new(3);
    let first = LossInputs::random(&lv.sampler, n, 1e-3, &mut rng).unwrap();
    let g = upload_inputs(&first, n, res, v);
    let regressor = f64s(&model.rig.regressor);
    let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, LossWeights::default(), n)
        .unwrap()
        .with_regressor(ctx(), &model.rig.regressor)
        .unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &g.pred, &g.gt, &g.gv, &grad, false, &terms, 0)
        .unwrap();
    let recording = rec.finish().unwrap();
    for step in 0..3 {
        let inp = LossInputs::random(&lv.sampler, n, 1e-3, &mut rng).unwrap();
        g.pred.upload(ctx(), &to_f32(&inp.pred)).unwrap();
        g.gt.upload(ctx(), &to_f32(&inp.gt)).unwrap();
        g.gv.upload(ctx(), &to_f32(&inp.gt_vertices)).unwrap();
        recording.run(ctx()).unwrap();
        let want = level_loss_ref(
            &lv.sampler,
            &f64s(&lv.mask),
            LossWeights::default(),
            Some(&regressor),
            &inp.pred,
            &inp.gt,
            &inp.gt_vertices,
            n,
        )
        .unwrap();
        let out = download_many(ctx(), &[&grad, &terms]).unwrap();
        assert_close(
            &format!("grad step {step}"),
            &out[0],
            &to_f32(&want.grad),
            1e-5,
        );
        assert_close("terms", &out[1], &to_f32(&want.terms), 1e-5);
        // The default λ: the paper's three terms count, E_joints is reported but weighs 0.
        let total: f64 = want.terms[..3].iter().sum();
        assert!(want.terms[3] > 0.0);
        assert!((total - want.total).abs() <= 1e-12 * total.abs());
    }
}

/// SRNet's loss (λ_grad = 0) on the fine template's map.
#[test]
fn sr_loss_on_fine_template() {
    let model = HandModel::generic().unwrap();
    let fine = FineHand::new(&model).unwrap();
    let (res, n) = (32, 1);
    let lv = level(&fine.mesh, res);
    let v = lv.sampler.vertex_count;
    assert_eq!(v, fine.vertex_count());
    let mut rng = Rng::new(8);
    let inp = LossInputs::random(&lv.sampler, n, 1e-3, &mut rng).unwrap();
    let g = upload_inputs(&inp, n, res, v);
    let regressor = fine.regressor(&model);
    let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, LossWeights::SR, n)
        .unwrap()
        .with_regressor(ctx(), &regressor)
        .unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &g.pred, &g.gt, &g.gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let want = level_loss_ref(
        &lv.sampler,
        &f64s(&lv.mask),
        LossWeights::SR,
        Some(&f64s(&regressor)),
        &inp.pred,
        &inp.gt,
        &inp.gt_vertices,
        n,
    )
    .unwrap();
    let out = download_many(ctx(), &[&grad, &terms]).unwrap();
    assert_close("SR grad", &out[0], &to_f32(&want.grad), 1e-5);
    assert_close("SR terms", &out[1], &to_f32(&want.terms), 1e-5);
    assert!(want.terms[1] > 0.0, "E_grad's value is still reported");
    assert!((want.total - want.terms[0] - want.terms[2]).abs() < 1e-12);
}

/// An empty mask gives E_UV = E_grad = 0 and leaves only the E_verts gradient.
#[test]
fn empty_mask_is_zero_not_nan() {
    let model = HandModel::generic().unwrap();
    let (res, n) = (16, 1);
    let sampler = UvSampler::new(&model.template, res).unwrap();
    let v = sampler.vertex_count;
    let mask = Tensor::filled(ctx(), Shape::new(1, 1, res, res), 0.0, "mask").unwrap();
    let inp = LossInputs::random(&sampler, n, 1e-3, &mut Rng::new(1)).unwrap();
    let g = upload_inputs(&inp, n, res, v);
    let loss = UvLoss::new(ctx(), &mask, &sampler, LossWeights::default(), n).unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &g.pred, &g.gt, &g.gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let zeros = vec![0.0; res * res];
    let want = level_loss_ref(
        &sampler,
        &zeros,
        LossWeights::default(),
        None,
        &inp.pred,
        &inp.gt,
        &inp.gt_vertices,
        n,
    )
    .unwrap();
    let out = download_many(ctx(), &[&grad, &terms]).unwrap();
    assert_eq!(&out[1][..2], &[0.0, 0.0]);
    assert!(out[1][2] > 0.0);
    assert_eq!(out[1][3], 0.0, "no regressor set: E_joints is 0");
    assert_close("grad", &out[0], &to_f32(&want.grad), 1e-5);
}

#[test]
fn bad_shapes_are_errors() {
    let model = HandModel::generic().unwrap();
    let (res, n) = (16, 2);
    let lv = level(&model.template, res);
    let v = lv.sampler.vertex_count;
    let w = LossWeights::default();
    // Mask of the wrong size, batch 0, a non-finite weight.
    let small = Tensor::filled(ctx(), Shape::new(1, 1, 8, 8), 1.0, "mask").unwrap();
    assert!(UvLoss::new(ctx(), &small, &lv.sampler, w, n).is_err());
    assert!(UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, w, 0).is_err());
    let nan = LossWeights {
        grad: f32::NAN,
        ..w
    };
    assert!(UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, nan, n).is_err());
    let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, w, n).unwrap();
    let map = || poisoned(map_shape(n, res));
    let (pred, gt, grad) = (map(), map(), map());
    let gv = poisoned(vertex_shape(n, v));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    // Another batch, another R, wrong vertex count, terms slot out of range, aliasing.
    let other_n = poisoned(map_shape(n + 1, res));
    let other_r = poisoned(map_shape(n, res + 1));
    let bad_v = poisoned(vertex_shape(n, v - 1));
    for e in [
        loss.record(&mut rec, &other_n, &gt, &gv, &grad, false, &terms, 0),
        loss.record(&mut rec, &pred, &other_r, &gv, &grad, false, &terms, 0),
        loss.record(&mut rec, &pred, &gt, &gv, &other_r, false, &terms, 0),
        loss.record(&mut rec, &pred, &gt, &bad_v, &grad, false, &terms, 0),
        loss.record(&mut rec, &pred, &gt, &gv, &grad, false, &terms, 1),
        loss.record(&mut rec, &pred, &gt, &gv, &pred, true, &terms, 0),
    ] {
        let e = e.unwrap_err().to_string();
        assert!(e.contains("uv_loss"), "{e}");
    }
    assert_eq!(rec.dispatch_count(), 0, "nothing recorded on error");
}

#[test]
fn bad_regressors_are_errors() {
    let model = HandModel::generic().unwrap();
    let (res, n) = (16, 1);
    let lv = level(&model.template, res);
    let v = lv.sampler.vertex_count;
    let plan = |w| UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, w, n).unwrap();
    let mut nan = model.rig.regressor.clone();
    nan[5] = f32::NAN;
    for bad in [vec![], vec![0.0; 21 * v + 1], vec![0.0; v - 1], nan] {
        let e = plan(LossWeights::default())
            .with_regressor(ctx(), &bad)
            .err()
            .expect("a bad regressor is refused")
            .to_string();
        assert!(e.contains("uv_loss") && e.contains("regressor"), "{e}");
    }
    // λ_joints without a regressor cannot silently train on a zero term.
    let loss = plan(weights(1.0, 1.0, 1.0, 0.5));
    let map = || poisoned(map_shape(n, res));
    let (pred, gt, grad) = (map(), map(), map());
    let gv = poisoned(vertex_shape(n, v));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    let e = loss
        .record(&mut rec, &pred, &gt, &gv, &grad, false, &terms, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("λ_joints"), "{e}");
    assert_eq!(rec.dispatch_count(), 0);
}

/// The regressor's rows are convex, so a mesh shifted by t has every keypoint shifted by t:
/// E_joints is mean |t| whatever the pose, while E_verts is the same mean. Shifted by a field
/// that averages to 0 around each keypoint instead, E_joints is far below E_verts.
#[test]
fn keypoint_term_sees_shifts_of_the_keypoints() {
    let model = HandModel::generic().unwrap();
    let (res, n) = (32, 2);
    let lv = level(&model.template, res);
    let v = lv.sampler.vertex_count;
    let mut rng = Rng::new(17);
    let pred: Vec<f64> = (0..n * 3 * res * res)
        .map(|_| rng.uniform(-1.0, 1.0) as f64)
        .collect();
    let verts = lv.sampler.uv_to_mesh_ref(&pred, n).unwrap();
    let shift = [[0.03, -0.02, 0.05], [-0.04, 0.01, 0.02]];
    let shifted: Vec<f64> = verts
        .iter()
        .enumerate()
        .map(|(i, x)| x - shift[i / (3 * v)][i % 3])
        .collect();
    let mean_abs: f64 = shift.iter().flatten().map(|t: &f64| t.abs()).sum::<f64>() / 6.0;
    let loss = UvLoss::new(
        ctx(),
        &lv.mask_t,
        &lv.sampler,
        weights(0.0, 0.0, 0.0, 1.0),
        n,
    )
    .unwrap()
    .with_regressor(ctx(), &model.rig.regressor)
    .unwrap();
    let upload_map =
        |x: &[f64]| Tensor::from_data(ctx(), map_shape(n, res), &to_f32(x), "map").unwrap();
    let (pred_t, gt_t) = (upload_map(&pred), upload_map(&pred));
    let gv = Tensor::from_data(ctx(), vertex_shape(n, v), &to_f32(&shifted), "gv").unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &pred_t, &gt_t, &gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let out = terms.download(ctx()).unwrap();
    assert!(
        (out[3] as f64 - mean_abs).abs() < 1e-5,
        "{} vs {mean_abs}",
        out[3]
    );
    assert!(
        (out[2] as f64 - mean_abs).abs() < 1e-5,
        "{} vs {mean_abs}",
        out[2]
    );
    // Alternating ±0.05 per vertex: each keypoint averages many of them.
    let zigzag: Vec<f64> = verts
        .iter()
        .enumerate()
        .map(|(i, x)| x + if (i / 3) % 2 == 0 { 0.05 } else { -0.05 })
        .collect();
    gv.upload(ctx(), &to_f32(&zigzag)).unwrap();
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &pred_t, &gt_t, &gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let out = terms.download(ctx()).unwrap();
    assert!((out[2] - 0.05).abs() < 1e-6, "E_verts {}", out[2]);
    assert!(
        out[3] < 0.5 * out[2],
        "E_joints {} against E_verts {}",
        out[3],
        out[2]
    );
}
