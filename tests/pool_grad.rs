mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::gradcheck::format_table;
use i2uv::ops::pool::{max_pool2d, max_pool2d_argmax_ref, max_pool2d_output};
use i2uv::ops::pool_grad::{gradcheck, max_pool2d_backward, max_pool2d_backward_ref};
use i2uv::{Recorder, Shape};

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn every_gradcheck_row_passes() {
    let rows = gradcheck(ctx(), &mut rng(71)).unwrap();
    assert!(rows.len() >= 9);
    assert!(rows.iter().all(|r| r.passed()), "{}", format_table(&rows));
}

#[test]
fn backward_matches_reference_both_modes() {
    let mut r = rng(72);
    let cases = [
        (Shape::new(2, 5, 13, 13), 3, 2, 1),
        (Shape::new(1, 3, 14, 9), 3, 2, 1),
        (Shape::new(2, 4, 7, 8), 2, 2, 0),
        (Shape::new(1, 2, 9, 6), 3, 1, 1),
        (Shape::new(1, 3, 11, 10), 5, 3, 2),
        (Shape::new(1, 2, 10, 10), 2, 3, 0),
        (Shape::new(2, 3, 1, 1), 3, 2, 1),
        (Shape::new(8, 64, 64, 64), 3, 2, 1),
    ];
    for (shape, k, s, p) in cases {
        let o = max_pool2d_output(shape, k, s, p);
        // Half the cases with heavy ties (values from a small set).
        let mut x = random(shape, &mut r);
        if shape.h % 2 == 1 {
            x.data.iter_mut().for_each(|v| *v = (*v * 2.0).round());
        }
        let dy = random(o, &mut r);
        let preset = random(shape, &mut r);
        let want = max_pool2d_backward_ref(shape, &f64s(&x.data), &f64s(&dy.data), k, s, p);
        let want32: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        let want_acc: Vec<f32> = want
            .iter()
            .zip(&preset.data)
            .map(|(a, &b)| (a + b as f64) as f32)
            .collect();
        let (xt, dyt) = (upload(&x), upload(&dy));
        let out = poisoned(shape);
        let acc = upload(&preset);
        let mut rec = Recorder::new(ctx());
        max_pool2d_backward(&mut rec, &xt, &dyt, &out, k, s, p, false).unwrap();
        max_pool2d_backward(&mut rec, &xt, &dyt, &acc, k, s, p, true).unwrap();
        rec.run().unwrap();
        let what = format!("max_pool2d_backward {shape} k{k} s{s} p{p}");
        assert_close(&what, &out.download(ctx()).unwrap(), &want32, 1e-6);
        assert_close(&what, &acc.download(ctx()).unwrap(), &want_acc, 1e-6);
    }
}

#[test]
fn gradient_goes_to_the_element_the_forward_picked() {
    // Many ties: the GPU forward's value at each window must be x[argmax], and with dy = one-hot
    // per window, dx must be 1 exactly at the picked element.
    let mut r = rng(73);
    let shape = Shape::new(1, 2, 9, 9);
    let (k, s, p) = (3, 2, 1);
    let o = max_pool2d_output(shape, k, s, p);
    let mut x = random(shape, &mut r);
    x.data.iter_mut().for_each(|v| *v = v.signum());
    let xt = upload(&x);
    let y = poisoned(o);
    let mut rec = Recorder::new(ctx());
    max_pool2d(&mut rec, &xt, &y, k, s, p).unwrap();
    rec.run().unwrap();
    let y = y.download(ctx()).unwrap();
    let picks = max_pool2d_argmax_ref(shape, &f64s(&x.data), k, s, p);
    for (j, &i) in picks.iter().enumerate() {
        assert_eq!(y[j], x.data[i], "window {j}");
        let mut dy = HostTensor::zeros(o);
        dy.data[j] = 1.0;
        let dx = poisoned(shape);
        let mut rec = Recorder::new(ctx());
        max_pool2d_backward(&mut rec, &xt, &upload(&dy), &dx, k, s, p, false).unwrap();
        rec.run().unwrap();
        let dx = dx.download(ctx()).unwrap();
        for (e, &v) in dx.iter().enumerate() {
            assert_eq!(v, if e == i { 1.0 } else { 0.0 }, "window {j}, element {e}");
        }
        if j > 12 {
            break;
        }
    }
}

#[test]
fn bad_shapes_are_errors() {
    let mut r = rng(74);
    let x = upload(&random(Shape::new(1, 2, 8, 8), &mut r));
    let dy = upload(&random(Shape::new(1, 2, 4, 4), &mut r));
    let mut rec = Recorder::new(ctx());
    let bad_dy = poisoned(Shape::new(1, 2, 5, 4));
    let e = max_pool2d_backward(
        &mut rec,
        &x,
        &bad_dy,
        &poisoned(Shape::new(1, 2, 8, 8)),
        3,
        2,
        1,
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("max_pool2d_backward") && e.contains("[1, 2, 4, 4]"),
        "{e}"
    );
    let e = max_pool2d_backward(
        &mut rec,
        &x,
        &dy,
        &poisoned(Shape::new(1, 2, 8, 7)),
        3,
        2,
        1,
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("grad_x"), "{e}");
    assert!(max_pool2d_backward(
        &mut rec,
        &x,
        &dy,
        &poisoned(Shape::new(1, 2, 8, 8)),
        0,
        2,
        1,
        false
    )
    .is_err());
    assert!(max_pool2d_backward(
        &mut rec,
        &x,
        &dy,
        &poisoned(Shape::new(1, 2, 8, 8)),
        2,
        2,
        2,
        false
    )
    .is_err());
    assert_eq!(rec.dispatch_count(), 0);
}
