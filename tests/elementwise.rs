mod common;

use common::*;
use i2uv::ops::elementwise::{binary, binary_ref, unary, unary_ref, Binary, Unary};
use i2uv::{Recorder, Shape};

const SHAPES: [Shape; 3] = [
    Shape::new(2, 5, 13, 13),
    Shape::new(1, 3, 7, 11),
    // Larger than 65535 workgroups of 256: exercises the 2D grid split.
    Shape::new(2, 33, 512, 520),
];

#[test]
fn unary_ops_match_reference() {
    let mut r = rng(1);
    for shape in SHAPES {
        let x = random(shape, &mut r);
        for op in [Unary::Relu, Unary::Sigmoid] {
            let out = poisoned(shape);
            let mut rec = Recorder::new(ctx());
            unary(&mut rec, op, &upload(&x), &out).unwrap();
            rec.run().unwrap();
            let got = out.download(ctx()).unwrap();
            assert_close(
                &format!("{op:?} {shape}"),
                &got,
                &unary_ref(op, &x.data),
                1e-5,
            );
        }
    }
}

#[test]
fn binary_ops_match_reference() {
    let mut r = rng(2);
    for shape in SHAPES {
        let a = random(shape, &mut r);
        let b = random(shape, &mut r);
        for op in [Binary::Add, Binary::AddRelu] {
            let out = poisoned(shape);
            let mut rec = Recorder::new(ctx());
            binary(&mut rec, op, &upload(&a), &upload(&b), &out).unwrap();
            rec.run().unwrap();
            let got = out.download(ctx()).unwrap();
            assert_close(
                &format!("{op:?} {shape}"),
                &got,
                &binary_ref(op, &a.data, &b.data),
                1e-5,
            );
        }
    }
}

#[test]
fn shape_mismatch_is_an_error() {
    let a = upload(&random(Shape::new(1, 2, 3, 4), &mut rng(3)));
    let out = poisoned(Shape::new(1, 2, 3, 5));
    let mut rec = Recorder::new(ctx());
    let err = unary(&mut rec, Unary::Relu, &a, &out).unwrap_err();
    assert!(err.to_string().contains("relu"), "{err}");
}

#[test]
fn writing_an_input_in_place_is_refused() {
    let a = upload(&random(Shape::new(1, 2, 3, 4), &mut rng(4)));
    let mut rec = Recorder::new(ctx());
    let err = binary(&mut rec, Binary::Add, &a, &a.clone(), &a).unwrap_err();
    assert!(err.to_string().contains("also bound"), "{err}");
}

#[test]
fn a_recording_replays() {
    let shape = Shape::new(1, 4, 9, 9);
    let x = random(shape, &mut rng(5));
    let input = upload(&x);
    let out = poisoned(shape);
    let mut rec = Recorder::new(ctx());
    unary(&mut rec, Unary::Sigmoid, &input, &out).unwrap();
    let recording = rec.finish().unwrap();
    recording.run(ctx()).unwrap();
    // New input, same recording: the output follows.
    let x2 = random(shape, &mut rng(6));
    input.upload(ctx(), &x2.data).unwrap();
    recording.run(ctx()).unwrap();
    let got = out.download(ctx()).unwrap();
    assert_close("replay", &got, &unary_ref(Unary::Sigmoid, &x2.data), 1e-5);
}
