mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::ops::grid_sample::{grid_sample_uv, grid_sample_uv_ref};
use i2uv::{Recorder, Shape};

fn out_shape(f: Shape, g: Shape) -> Shape {
    Shape::new(f.n, f.c, g.h, g.w)
}

fn run(features: &HostTensor, uv: &HostTensor) -> Vec<f32> {
    let out = poisoned(out_shape(features.shape, uv.shape));
    let mut rec = Recorder::new(ctx());
    grid_sample_uv(&mut rec, &upload(features), &upload(uv), &out).unwrap();
    rec.run().unwrap();
    out.download(ctx()).unwrap()
}

/// UV values uniform in [−0.1, 1.1], with a sprinkling of exact 0s and 1s.
fn uv_map(shape: Shape, r: &mut Rng) -> HostTensor {
    let mut uv = HostTensor::uniform(shape, -0.1, 1.1, r);
    for v in uv.data.iter_mut() {
        match r.next_u64() % 8 {
            0 => *v = 0.0,
            1 => *v = 1.0,
            _ => {}
        }
    }
    uv
}

const CASES: [(Shape, Shape); 7] = [
    (Shape::new(2, 5, 13, 13), Shape::new(2, 3, 13, 13)),
    (Shape::new(2, 7, 9, 14), Shape::new(2, 2, 6, 17)),
    // More channels than one invocation handles (16 on a CPU driver, 4 on a GPU), with a remainder.
    (Shape::new(1, 37, 8, 8), Shape::new(1, 3, 16, 16)),
    (Shape::new(2, 3, 16, 16), Shape::new(2, 3, 8, 8)),
    (Shape::new(1, 4, 1, 1), Shape::new(1, 2, 5, 3)),
    (Shape::new(1, 3, 1, 7), Shape::new(1, 2, 4, 4)),
    (Shape::new(2, 6, 5, 5), Shape::new(2, 3, 1, 1)),
];

#[test]
fn grid_sample_matches_reference() {
    let mut r = rng(41);
    for (fs, gs) in CASES {
        let features = random(fs, &mut r);
        let uv = uv_map(gs, &mut r);
        let got = run(&features, &uv);
        let want = reference(&features, &uv);
        assert_eq!(want.shape, out_shape(fs, gs));
        assert_close(&format!("grid_sample {fs} at {gs}"), &got, &want.data, 1e-4);
    }
}

#[test]
fn far_outside_is_zero() {
    let mut r = rng(44);
    let features = random(Shape::new(1, 3, 6, 6), &mut r);
    let mut uv = HostTensor::uniform(Shape::new(1, 2, 4, 4), -3.0, 4.0, &mut r);
    uv.data[0] = -1e9;
    uv.data[1] = 1e9;
    uv.data[16] = 2.0;
    uv.data[17] = -2.0;
    let got = run(&features, &uv);
    let want = reference(&features, &uv);
    for (i, (g, w)) in got.iter().zip(&want.data).enumerate() {
        assert!((g - w).abs() <= 1e-5, "#{i}: got {g}, expected {w}");
    }
    for c in 0..3 {
        assert_eq!(got[c * 16], 0.0);
        assert_eq!(got[c * 16 + 1], 0.0);
    }
}

#[test]
fn hand_checked() {
    // features[c, y, x] = 100c + 4y + x on a 3×4 map (bilinear sampling reproduces it inside).
    let fs = Shape::new(1, 2, 3, 4);
    let features = HostTensor::new(
        fs,
        (0..2 * 12)
            .map(|i| (100 * (i / 12) + i % 12) as f32)
            .collect(),
    );
    // (u, v) per grid point; channel 2 (depth) is ignored.
    let points: [(f32, f32); 8] = [
        (0.0, 0.0),        // features[.., 0, 0]
        (1.0, 1.0),        // features[.., 2, 3], the last element
        (1.0, 0.0),        // features[.., 0, 3]
        (0.0, 1.0),        // features[.., 2, 0]
        (0.5, 0.5),        // x 1.5, y 1: between [1,1] and [1,2]
        (-1.0, -1.0),      // wholly outside: 0
        (-1.0 / 6.0, 0.0), // x −0.5: half of features[.., 0, 0]
        (1.0, 1.0 + 0.25), // y 2.5: half of features[.., 2, 3]
    ];
    let gs = Shape::new(1, 3, 2, 4);
    let mut uv = HostTensor::new(gs, vec![7.0; gs.len()]);
    for (i, &(u, v)) in points.iter().enumerate() {
        uv.data[i] = u;
        uv.data[8 + i] = v;
    }
    let at = |c: f32, y: f32, x: f32| 100.0 * c + 4.0 * y + x;
    let mut want = Vec::new();
    for c in 0..2 {
        let c = c as f32;
        want.extend([
            at(c, 0.0, 0.0),
            at(c, 2.0, 3.0),
            at(c, 0.0, 3.0),
            at(c, 2.0, 0.0),
            at(c, 1.0, 1.5),
            0.0,
            0.5 * at(c, 0.0, 0.0),
            0.5 * at(c, 2.0, 3.0),
        ]);
    }
    let got = run(&features, &uv);
    assert_close("hand-checked gpu", &got, &want, 1e-6);
    assert_close(
        "hand-checked ref",
        &reference(&features, &uv).data,
        &want,
        1e-6,
    );
    // The exact corners are exact.
    for c in 0..2 {
        assert_eq!(got[8 * c], features.at(0, c, 0, 0));
        assert_eq!(got[8 * c + 1], features.at(0, c, 2, 3));
    }
}

#[test]
fn shape_mismatch_is_an_error() {
    let mut r = rng(46);
    let f = upload(&random(Shape::new(2, 4, 6, 6), &mut r));
    let uv = upload(&random(Shape::new(2, 3, 5, 7), &mut r));
    let mut rec = Recorder::new(ctx());
    let msg = |r: i2uv::Result<()>| r.unwrap_err().to_string();

    let e = msg(grid_sample_uv(
        &mut rec,
        &f,
        &uv,
        &poisoned(Shape::new(2, 4, 6, 6)),
    ));
    assert!(
        e.contains("grid_sample_uv") && e.contains("[2, 4, 5, 7]"),
        "{e}"
    );

    let uv1 = upload(&random(Shape::new(2, 1, 5, 7), &mut r));
    let e = msg(grid_sample_uv(
        &mut rec,
        &f,
        &uv1,
        &poisoned(Shape::new(2, 4, 5, 7)),
    ));
    assert!(e.contains("2 channels"), "{e}");

    let uv_batch = upload(&random(Shape::new(1, 3, 5, 7), &mut r));
    let e = msg(grid_sample_uv(
        &mut rec,
        &f,
        &uv_batch,
        &poisoned(Shape::new(2, 4, 5, 7)),
    ));
    assert!(e.contains("batch"), "{e}");
    assert_eq!(rec.dispatch_count(), 0);
}

/// The f64 reference on host tensors (rounded back to f32 for the comparison).
fn reference(features: &HostTensor, uv: &HostTensor) -> HostTensor {
    let (f, g) = (features.shape, uv.shape);
    let y = grid_sample_uv_ref(f, &features.to_f64(), g, &uv.to_f64());
    HostTensor::from_f64(Shape::new(f.n, f.c, g.h, g.w), &y)
}
