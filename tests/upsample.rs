mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::ops::upsample::{
    upsample_bilinear2x, upsample_bilinear2x_output, upsample_bilinear2x_ref,
};
use i2uv::{Recorder, Shape};

fn run(x: &HostTensor) -> Vec<f32> {
    let out = poisoned(upsample_bilinear2x_output(x.shape));
    let mut rec = Recorder::new(ctx());
    upsample_bilinear2x(&mut rec, &upload(x), &out).unwrap();
    rec.run().unwrap();
    out.download(ctx()).unwrap()
}

#[test]
fn upsample_matches_reference() {
    let mut r = rng(31);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(1, 3, 7, 11),
        Shape::new(2, 4, 1, 1),
        Shape::new(1, 2, 1, 6),
        Shape::new(1, 3, 5, 1),
        // Output widths that are whole runs of 8 (stored as vec4s): one run, several, batch 2.
        Shape::new(1, 3, 9, 4),
        Shape::new(2, 3, 5, 12),
        Shape::new(1, 8, 16, 16),
        // 130 columns: 16 whole runs and one of 2.
        Shape::new(2, 16, 64, 65),
    ] {
        let x = random(shape, &mut r);
        let got = run(&x);
        let want = reference(&x);
        assert_eq!(
            want.shape,
            Shape::new(shape.n, shape.c, 2 * shape.h, 2 * shape.w)
        );
        assert_close(&format!("upsample {shape}"), &got, &want.data, 1e-4);
    }
}

#[test]
fn hand_checked_2x2() {
    // [[0, 1], [2, 3]] → 4×4 at source positions 0, 1/3, 2/3, 1 along each axis: the map is
    // linear (v = x + 2y), so out[oy][ox] = ox/3 + 2·oy/3.
    let x = HostTensor::new(Shape::new(1, 1, 2, 2), vec![0.0, 1.0, 2.0, 3.0]);
    let want: Vec<f32> = (0..16)
        .map(|i| ((i % 4) as f32 + 2.0 * (i / 4) as f32) / 3.0)
        .collect();
    assert_close("2x2 gpu", &run(&x), &want, 1e-6);
    assert_close("2x2 ref", &reference(&x).data, &want, 1e-7);
    // Corners are copied exactly.
    let got = run(&x);
    assert_eq!([got[0], got[3], got[12], got[15]], [0.0, 1.0, 2.0, 3.0]);
}

#[test]
fn hand_checked_1x1_and_3x1() {
    let x = HostTensor::new(Shape::new(2, 1, 1, 1), vec![2.5, -4.0]);
    assert_eq!(run(&x), [2.5, 2.5, 2.5, 2.5, -4.0, -4.0, -4.0, -4.0]);
    // 3 rows → 6 at positions 0, 0.4, 0.8, 1.2, 1.6, 2 over values 0, 10, 20; 1 column → 2 equal.
    let x = HostTensor::new(Shape::new(1, 1, 3, 1), vec![0.0, 10.0, 20.0]);
    let want = [
        0.0, 0.0, 4.0, 4.0, 8.0, 8.0, 12.0, 12.0, 16.0, 16.0, 20.0, 20.0,
    ];
    assert_close("3x1", &run(&x), &want, 1e-6);
}

#[test]
fn shape_mismatch_is_an_error() {
    let x = upload(&random(Shape::new(1, 2, 3, 4), &mut rng(32)));
    let mut rec = Recorder::new(ctx());
    for bad in [
        Shape::new(1, 2, 6, 7),
        Shape::new(1, 3, 6, 8),
        Shape::new(2, 2, 6, 8),
    ] {
        let e = upsample_bilinear2x(&mut rec, &x, &poisoned(bad))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("upsample_bilinear2x") && e.contains("[1, 2, 6, 8]"),
            "{e}"
        );
    }
    assert_eq!(rec.dispatch_count(), 0);
}

/// The f64 reference on host tensors (rounded back to f32 for the comparison).
fn reference(x: &HostTensor) -> HostTensor {
    let y = upsample_bilinear2x_ref(x.shape, &x.to_f64());
    HostTensor::from_f64(upsample_bilinear2x_output(x.shape), &y)
}
