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
    assert_eq!(rows.len(), 11);
    for r in &rows {
        assert!(r.passed(), "{r:?}");
    }
}

/// Odd R, batch 2, random λ: overwrite (NaN-poisoned gradient) and accumulate (random preset)
/// against the f64 reference, terms in a non-zero slot with the other slots left alone,
/// bit-identical on a second run.
#[test]
fn gpu_matches_reference_both_modes() {
    let model = HandModel::generic().unwrap();
    let mut rng = Rng::new(21);
    for (res, n) in [(13, 2), (32, 3)] {
        let lv = level(&model.template, res);
        let v = lv.sampler.vertex_count;
        let weights = LossWeights {
            uv: 0.9,
            grad: 1.7,
            verts: 2.5,
        };
        let inp = LossInputs::random(&lv.sampler, n, 1e-3, &mut rng).unwrap();
        let want = level_loss_ref(
            &lv.sampler,
            &f64s(&lv.mask),
            weights,
            &inp.pred,
            &inp.gt,
            &inp.gt_vertices,
            n,
        )
        .unwrap();
        let g = upload_inputs(&inp, n, res, v);
        let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, weights, n).unwrap();
        let preset_terms: Vec<f32> = (0..12).map(|i| 100.0 + i as f32).collect();
        for accumulate in [false, true] {
            let preset = random(map_shape(n, res), &mut rng);
            let grad = if accumulate {
                upload(&preset)
            } else {
                poisoned(map_shape(n, res))
            };
            let terms = Tensor::from_data(ctx(), Shape::flat(12), &preset_terms, "terms").unwrap();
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
            assert_close("terms", &out[1][6..9], &to_f32(&want.terms), 1e-5);
            let mut others = out[1].clone();
            others.drain(6..9);
            let mut preset_others = preset_terms.clone();
            preset_others.drain(6..9);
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
    let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, LossWeights::default(), n).unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(3));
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
        // The total with λ = 1 is the sum of the terms.
        let total: f64 = want.terms.iter().sum();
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
    let loss = UvLoss::new(ctx(), &lv.mask_t, &lv.sampler, LossWeights::SR, n).unwrap();
    let grad = poisoned(map_shape(n, res));
    let terms = poisoned(Shape::flat(3));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &g.pred, &g.gt, &g.gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let want = level_loss_ref(
        &lv.sampler,
        &f64s(&lv.mask),
        LossWeights::SR,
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
    let terms = poisoned(Shape::flat(3));
    let mut rec = Recorder::new(ctx());
    loss.record(&mut rec, &g.pred, &g.gt, &g.gv, &grad, false, &terms, 0)
        .unwrap();
    rec.run().unwrap();
    let zeros = vec![0.0; res * res];
    let want = level_loss_ref(
        &sampler,
        &zeros,
        LossWeights::default(),
        &inp.pred,
        &inp.gt,
        &inp.gt_vertices,
        n,
    )
    .unwrap();
    let out = download_many(ctx(), &[&grad, &terms]).unwrap();
    assert_eq!(&out[1][..2], &[0.0, 0.0]);
    assert!(out[1][2] > 0.0);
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
    let terms = poisoned(Shape::flat(3));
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
