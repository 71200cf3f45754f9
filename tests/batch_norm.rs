mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::ops::batch_norm::{fold_batch_norm, BatchNorm};
use i2uv::ops::batch_norm_train::{batch_norm_ref, BnMode};
use i2uv::ops::conv2d::Activation;
use i2uv::{Recorder, Shape};

struct Stats {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    mean: Vec<f32>,
    var: Vec<f32>,
}

fn stats(c: usize, r: &mut Rng) -> Stats {
    let mut draw = |lo, hi| (0..c).map(|_| r.uniform(lo, hi)).collect::<Vec<f32>>();
    Stats {
        gamma: draw(0.5, 1.5),
        beta: draw(-0.5, 0.5),
        mean: draw(-0.3, 0.3),
        var: draw(0.1, 2.0),
    }
}

fn run(x: &HostTensor, s: &Stats, eps: f32) -> Vec<f32> {
    let (scale, shift) = fold_batch_norm(&s.gamma, &s.beta, &s.mean, &s.var, eps).unwrap();
    let bn = BatchNorm::new(ctx(), &scale, &shift).unwrap();
    let out = poisoned(x.shape);
    let mut rec = Recorder::new(ctx());
    bn.record(&mut rec, &upload(x), &out).unwrap();
    rec.run().unwrap();
    out.download(ctx()).unwrap()
}

#[test]
fn batch_norm_matches_reference() {
    let mut r = rng(11);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(1, 3, 7, 11),
        Shape::new(3, 64, 1, 1),
        Shape::new(2, 33, 64, 65),
    ] {
        let x = random(shape, &mut r);
        let s = stats(shape.c, &mut r);
        let got = run(&x, &s, 1e-5);
        let want = reference(&x, &s.gamma, &s.beta, &s.mean, &s.var, 1e-5);
        assert_close(&format!("batch_norm {shape}"), &got, &want.data, 1e-5);
    }
}

#[test]
fn from_stats_equals_folding() {
    let mut r = rng(12);
    let x = random(Shape::new(2, 4, 5, 6), &mut r);
    let s = stats(4, &mut r);
    let bn = BatchNorm::from_stats(ctx(), &s.gamma, &s.beta, &s.mean, &s.var, 1e-3).unwrap();
    assert_eq!(bn.channels(), 4);
    let out = poisoned(x.shape);
    let mut rec = Recorder::new(ctx());
    bn.record(&mut rec, &upload(&x), &out).unwrap();
    rec.run().unwrap();
    let want = reference(&x, &s.gamma, &s.beta, &s.mean, &s.var, 1e-3);
    assert_close(
        "from_stats",
        &out.download(ctx()).unwrap(),
        &want.data,
        1e-5,
    );
}

#[test]
fn hand_checked() {
    // Channel 0: gamma 2, beta 1, mean 3, var 4, eps 0 → y = (x − 3)/2·2 + 1 = x − 2.
    // Channel 1: gamma −1, beta 0.5, mean −1, var 0.25 → y = −(x + 1)·2 + 0.5.
    let (gamma, beta, mean, var) = ([2.0, -1.0], [1.0, 0.5], [3.0, -1.0], [4.0, 0.25]);
    let (scale, shift) = fold_batch_norm(&gamma, &beta, &mean, &var, 0.0).unwrap();
    assert_eq!(scale, vec![1.0, -2.0]);
    assert_eq!(shift, vec![-2.0, -1.5]);
    let x = HostTensor::new(Shape::new(1, 2, 1, 2), vec![5.0, 0.0, 1.0, -1.0]);
    let want = [3.0, -2.0, -3.5, 0.5];
    let s = Stats {
        gamma: gamma.to_vec(),
        beta: beta.to_vec(),
        mean: mean.to_vec(),
        var: var.to_vec(),
    };
    assert_eq!(run(&x, &s, 0.0), want);
    assert_eq!(reference(&x, &gamma, &beta, &mean, &var, 0.0).data, want);
}

#[test]
fn shape_mismatch_is_an_error() {
    let bn = BatchNorm::new(ctx(), &[1.0; 3], &[0.0; 3]).unwrap();
    let x = upload(&random(Shape::new(1, 4, 3, 3), &mut rng(13)));
    let mut rec = Recorder::new(ctx());
    let err = bn
        .record(&mut rec, &x, &poisoned(Shape::new(1, 4, 3, 3)))
        .unwrap_err();
    assert!(err.to_string().contains("batch_norm"), "{err}");
    assert!(err.to_string().contains("channels"), "{err}");

    let x = upload(&random(Shape::new(1, 3, 3, 3), &mut rng(14)));
    let err = bn
        .record(&mut rec, &x, &poisoned(Shape::new(1, 3, 3, 4)))
        .unwrap_err();
    assert!(err.to_string().contains("batch_norm"), "{err}");

    let err = BatchNorm::new(ctx(), &[1.0; 3], &[0.0; 2]).err().unwrap();
    assert!(err.to_string().contains("batch_norm"), "{err}");
    let err = BatchNorm::from_stats(ctx(), &[1.0; 3], &[0.0; 3], &[0.0; 3], &[1.0; 2], 1e-5)
        .err()
        .unwrap();
    assert!(err.to_string().contains("running_var"), "{err}");
    assert_eq!(rec.dispatch_count(), 0);
}

/// The f64 reference in frozen mode (the inference op's), on host tensors.
fn reference(
    x: &HostTensor,
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> HostTensor {
    let wide = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
    let f = batch_norm_ref(
        x.shape,
        BnMode::Frozen,
        &x.to_f64(),
        &wide(gamma),
        &wide(beta),
        &wide(mean),
        &wide(var),
        eps as f64,
        None,
        Activation::None,
    );
    HostTensor::from_f64(x.shape, &f.y)
}
