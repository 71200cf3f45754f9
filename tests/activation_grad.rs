mod common;

use common::*;
use i2uv::gradcheck::format_table;
use i2uv::ops::activation_grad::{
    accumulate, activation_backward, activation_backward_ref, copy, fill, gradcheck,
};
use i2uv::ops::conv2d::Activation;
use i2uv::{Recorder, Shape, Tensor};

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn every_gradcheck_row_passes() {
    let rows = gradcheck(ctx(), &mut rng(61)).unwrap();
    assert!(rows.len() >= 9);
    assert!(rows.iter().all(|r| r.passed()), "{}", format_table(&rows));
}

#[test]
fn activation_backward_odd_shapes_both_modes() {
    let mut r = rng(62);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(1, 1, 1, 1),
        Shape::new(1, 3, 7, 11),
        Shape::new(3, 64, 33, 35),
    ] {
        for act in [Activation::None, Activation::Relu, Activation::Sigmoid] {
            let mut y = random(shape, &mut r);
            if act == Activation::Sigmoid {
                y.data.iter_mut().for_each(|v| *v = 0.5 + 0.45 * *v);
            }
            let g = random(shape, &mut r);
            let preset = random(shape, &mut r);
            let want = activation_backward_ref(act, &f64s(&y.data), &f64s(&g.data));
            let want32: Vec<f32> = want.iter().map(|&v| v as f32).collect();
            let want_acc: Vec<f32> = want
                .iter()
                .zip(&preset.data)
                .map(|(a, &b)| (a + b as f64) as f32)
                .collect();
            let out = poisoned(shape);
            let acc = upload(&preset);
            let (yt, gt) = (upload(&y), upload(&g));
            let mut rec = Recorder::new(ctx());
            activation_backward(&mut rec, act, &yt, &gt, &out, false).unwrap();
            activation_backward(&mut rec, act, &yt, &gt, &acc, true).unwrap();
            rec.run().unwrap();
            let what = format!("{act:?} {shape}");
            assert_close(&what, &out.download(ctx()).unwrap(), &want32, 1e-6);
            assert_close(&what, &acc.download(ctx()).unwrap(), &want_acc, 1e-6);
        }
    }
}

#[test]
fn relu_mask_is_strictly_positive_output() {
    let y = Tensor::from_data(ctx(), Shape::flat(4), &[0.0, 1.0, -0.0, 2.0], "y").unwrap();
    let g = Tensor::from_data(ctx(), Shape::flat(4), &[5.0, 6.0, 7.0, 8.0], "g").unwrap();
    let out = poisoned(Shape::flat(4));
    let mut rec = Recorder::new(ctx());
    activation_backward(&mut rec, Activation::Relu, &y, &g, &out, false).unwrap();
    rec.run().unwrap();
    assert_eq!(out.download(ctx()).unwrap(), [0.0, 6.0, 0.0, 8.0]);
}

#[test]
fn accumulate_fill_copy() {
    let mut r = rng(63);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(1, 1, 1, 3),
        Shape::new(4, 32, 64, 64),
    ] {
        let a = random(shape, &mut r);
        let b = random(shape, &mut r);
        let (at, bt) = (upload(&a), upload(&b));
        let filled = poisoned(shape);
        let copied = poisoned(shape);
        let mut rec = Recorder::new(ctx());
        accumulate(&mut rec, &at, &bt, -0.75).unwrap();
        fill(&mut rec, &filled, 2.5).unwrap();
        copy(&mut rec, &at, &copied).unwrap();
        rec.run().unwrap();
        let want: Vec<f32> = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(&a, &b)| (b as f64 - 0.75 * a as f64) as f32)
            .collect();
        assert_close("accumulate", &bt.download(ctx()).unwrap(), &want, 1e-6);
        assert!(filled.download(ctx()).unwrap().iter().all(|&v| v == 2.5));
        assert_eq!(copied.download(ctx()).unwrap(), a.data);
    }
    // Equal element counts with different shapes are fine (flat views of parameters).
    let src = upload(&random(Shape::new(1, 6, 1, 1), &mut r));
    let dst = poisoned(Shape::flat(6));
    let mut rec = Recorder::new(ctx());
    copy(&mut rec, &src, &dst).unwrap();
    rec.run().unwrap();
    assert_eq!(dst.download(ctx()).unwrap(), src.download(ctx()).unwrap());
}

#[test]
fn bad_shapes_are_errors() {
    let mut r = rng(64);
    let a = upload(&random(Shape::new(1, 2, 3, 4), &mut r));
    let b = upload(&random(Shape::new(1, 2, 4, 3), &mut r));
    let c = upload(&random(Shape::new(1, 2, 3, 5), &mut r));
    let mut rec = Recorder::new(ctx());
    let e = activation_backward(&mut rec, Activation::Relu, &a, &b, &a, false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("activation_backward") && e.contains("[1, 2, 4, 3]"),
        "{e}"
    );
    let e = accumulate(&mut rec, &a, &c, 1.0).unwrap_err().to_string();
    assert!(
        e.contains("accumulate") && e.contains("[1, 2, 3, 5]"),
        "{e}"
    );
    let e = copy(&mut rec, &c, &a).unwrap_err().to_string();
    assert!(e.contains("copy"), "{e}");
    // The output may not alias an input.
    assert!(activation_backward(&mut rec, Activation::None, &a, &a, &a, true).is_err());
    assert_eq!(rec.dispatch_count(), 0);
}
