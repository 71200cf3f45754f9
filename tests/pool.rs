mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::ops::pool::{max_pool2d, max_pool2d_output, max_pool2d_ref};
use i2uv::{Recorder, Shape};

fn run(x: &HostTensor, k: usize, s: usize, p: usize) -> Vec<f32> {
    let out = poisoned(max_pool2d_output(x.shape, k, s, p));
    let mut rec = Recorder::new(ctx());
    max_pool2d(&mut rec, &upload(x), &out, k, s, p).unwrap();
    rec.run().unwrap();
    out.download(ctx()).unwrap()
}

#[test]
fn output_shape_follows_pytorch() {
    let s = |h, w| Shape::new(2, 3, h, w);
    // ResNet stem: 3×3, stride 2, pad 1.
    assert_eq!(max_pool2d_output(s(64, 64), 3, 2, 1), s(32, 32));
    assert_eq!(max_pool2d_output(s(13, 13), 3, 2, 1), s(7, 7));
    assert_eq!(max_pool2d_output(s(14, 9), 3, 2, 1), s(7, 5));
    assert_eq!(max_pool2d_output(s(7, 8), 2, 2, 0), s(3, 4));
    assert_eq!(max_pool2d_output(s(1, 1), 3, 2, 1), s(1, 1));
    assert_eq!(max_pool2d_output(s(2, 5), 3, 1, 0), s(0, 3));
}

#[test]
fn max_pool_matches_reference() {
    let mut r = rng(21);
    let cases = [
        (Shape::new(2, 5, 13, 13), 3, 2, 1),
        (Shape::new(1, 3, 14, 9), 3, 2, 1),
        (Shape::new(2, 4, 7, 8), 2, 2, 0),
        (Shape::new(1, 2, 9, 6), 3, 1, 1),
        (Shape::new(1, 3, 11, 10), 5, 3, 2),
        (Shape::new(2, 3, 1, 1), 3, 2, 1),
        // More than 65535 workgroups of 256 outputs: the 2D grid split.
        (Shape::new(1, 64, 513, 513), 3, 1, 1),
    ];
    for (shape, k, s, p) in cases {
        let x = random(shape, &mut r);
        let got = run(&x, k, s, p);
        let want = reference(&x, k, s, p);
        assert_close(
            &format!("max_pool2d {shape} k{k} s{s} p{p}"),
            &got,
            &want.data,
            1e-5,
        );
    }
}

#[test]
fn hand_checked_padding_is_minus_infinity() {
    // x = −(1 .. 16) on a 4×4 map: 3×3, stride 2, pad 1 windows clip to the top-left element of
    // each 2×2-ish block. Zero padding would give 0 everywhere.
    let x = HostTensor::new(
        Shape::new(1, 1, 4, 4),
        (0..16).map(|i| -(i as f32) - 1.0).collect(),
    );
    let want = [-1.0, -2.0, -5.0, -6.0];
    // Windows: rows {0,1} cols {0,1} → −1; rows {0,1} cols {1,2,3} → −2;
    // rows {1,2,3} cols {0,1} → −5; rows {1,2,3} cols {1,2,3} → −6.
    assert_eq!(run(&x, 3, 2, 1), want);
    assert_eq!(reference(&x, 3, 2, 1).data, want);
    // Increasing values: the bottom-right of each window wins.
    let x = HostTensor::new(Shape::new(1, 1, 4, 4), (0..16).map(|i| i as f32).collect());
    assert_eq!(run(&x, 3, 2, 1), [5.0, 7.0, 13.0, 15.0]);
}

#[test]
fn nan_propagates_like_pytorch() {
    let mut data: Vec<f32> = (0..16).map(|i| i as f32).collect();
    data[0] = f32::NAN;
    let x = HostTensor::new(Shape::new(1, 1, 4, 4), data);
    let got = run(&x, 3, 2, 1);
    assert!(got[0].is_nan(), "{got:?}");
    assert_eq!(&got[1..], &[7.0, 13.0, 15.0]);
    assert!(reference(&x, 3, 2, 1).data[0].is_nan());
}

#[test]
fn shape_mismatch_is_an_error() {
    let x = upload(&random(Shape::new(1, 2, 9, 9), &mut rng(22)));
    let mut rec = Recorder::new(ctx());
    let msg = |r: i2uv::Result<()>| r.unwrap_err().to_string();
    let e = msg(max_pool2d(
        &mut rec,
        &x,
        &poisoned(Shape::new(1, 2, 4, 4)),
        3,
        2,
        1,
    ));
    assert!(
        e.contains("max_pool2d") && e.contains("[1, 2, 5, 5]"),
        "{e}"
    );
    let e = msg(max_pool2d(
        &mut rec,
        &x,
        &poisoned(Shape::new(1, 2, 9, 9)),
        3,
        1,
        2,
    ));
    assert!(e.contains("padding"), "{e}");
    let e = msg(max_pool2d(
        &mut rec,
        &x,
        &poisoned(Shape::new(1, 2, 9, 9)),
        3,
        0,
        1,
    ));
    assert!(e.contains("stride"), "{e}");
    let e = msg(max_pool2d(
        &mut rec,
        &x,
        &poisoned(Shape::new(1, 2, 1, 1)),
        11,
        1,
        0,
    ));
    assert!(e.contains("smaller"), "{e}");
    assert_eq!(rec.dispatch_count(), 0);
}

/// The f64 reference on host tensors (rounded back to f32 for the comparison).
fn reference(x: &HostTensor, kernel: usize, stride: usize, pad: usize) -> HostTensor {
    let y = max_pool2d_ref(x.shape, &x.to_f64(), kernel, stride, pad);
    HostTensor::from_f64(max_pool2d_output(x.shape, kernel, stride, pad), &y)
}
