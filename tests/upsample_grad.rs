mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::ops::upsample::{upsample_bilinear2x, upsample_bilinear2x_output};
use i2uv::ops::upsample_grad::{
    gradcheck, upsample_bilinear2x_backward, upsample_bilinear2x_backward_ref,
};
use i2uv::{Recorder, Shape, Tensor};

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Runs the backward into `grad_x` (overwrite or accumulate) and downloads it.
fn run(grad_y: &HostTensor, grad_x: &Tensor, accumulate: bool) -> Vec<f32> {
    let mut rec = Recorder::new(ctx());
    upsample_bilinear2x_backward(&mut rec, &upload(grad_y), grad_x, accumulate).unwrap();
    rec.run().unwrap();
    grad_x.download(ctx()).unwrap()
}

const SHAPES: [Shape; 8] = [
    Shape::new(2, 5, 13, 13),
    Shape::new(1, 3, 7, 11),
    Shape::new(2, 4, 1, 1),
    Shape::new(1, 2, 1, 6),
    Shape::new(1, 3, 5, 1),
    Shape::new(1, 2, 2, 2),
    Shape::new(1, 8, 16, 16),
    Shape::new(2, 16, 64, 65),
];

#[test]
fn gradcheck_rows_pass() {
    let rows = gradcheck(ctx(), &mut rng(61)).unwrap();
    assert!(rows.len() >= 8);
    for r in &rows {
        assert!(r.passed(), "{r:?}");
    }
}

#[test]
fn backward_matches_reference_overwrite_and_accumulate() {
    let mut r = rng(62);
    for s in SHAPES {
        let grad_y = random(upsample_bilinear2x_output(s), &mut r);
        let want = upsample_bilinear2x_backward_ref(s, &widen(&grad_y.data));
        let want32: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        let got = run(&grad_y, &poisoned(s), false);
        assert_close(&format!("overwrite {s}"), &got, &want32, 1e-5);

        let preset = random(s, &mut r);
        let got = run(&grad_y, &upload(&preset), true);
        let want_acc: Vec<f32> = preset
            .data
            .iter()
            .zip(&want)
            .map(|(&p, &g)| (p as f64 + g) as f32)
            .collect();
        assert_close(&format!("accumulate {s}"), &got, &want_acc, 1e-5);
    }
}

#[test]
fn adjoint_of_the_gpu_forward() {
    // ⟨Up(x), g⟩ = ⟨x, Upᵀ(g)⟩ with the real forward kernel.
    let mut r = rng(63);
    for s in [Shape::new(2, 3, 9, 6), Shape::new(1, 2, 1, 5)] {
        let o = upsample_bilinear2x_output(s);
        let x = random(s, &mut r);
        let g = random(o, &mut r);
        let (up, back) = (poisoned(o), poisoned(s));
        let mut rec = Recorder::new(ctx());
        upsample_bilinear2x(&mut rec, &upload(&x), &up).unwrap();
        upsample_bilinear2x_backward(&mut rec, &upload(&g), &back, false).unwrap();
        rec.run().unwrap();
        let dot = |a: &[f32], b: &[f32]| -> f64 {
            a.iter().zip(b).map(|(&a, &b)| a as f64 * b as f64).sum()
        };
        let lhs = dot(&up.download(ctx()).unwrap(), &g.data);
        let rhs = dot(&x.data, &back.download(ctx()).unwrap());
        assert!(
            (lhs - rhs).abs() <= 1e-5 * lhs.abs().max(1.0),
            "{s}: {lhs} vs {rhs}"
        );
    }
}

#[test]
fn hand_checked_2x1() {
    // 2 columns → 4 at source positions 0, 1/3, 2/3, 1: column 0 reads them with weights
    // 1, 2/3, 1/3, 0; one row → 2 rows of weight 1 each.
    let grad_y = HostTensor::new(
        Shape::new(1, 1, 2, 4),
        vec![1.0, 3.0, 6.0, 9.0, 0.0, 3.0, 3.0, 0.0],
    );
    let got = run(&grad_y, &poisoned(Shape::new(1, 1, 1, 2)), false);
    // Row 0 gives 1 + 2 + 2 + 0 and 0 + 1 + 4 + 9, row 1 gives 0 + 2 + 1 + 0 and 0 + 1 + 2 + 0.
    let want = [8.0, 17.0];
    assert_close("2x1", &got, &want, 1e-6);
}

#[test]
fn bit_identical_runs() {
    let s = Shape::new(2, 5, 13, 13);
    let grad_y = random(upsample_bilinear2x_output(s), &mut rng(64));
    let a = run(&grad_y, &poisoned(s), false);
    let b = run(&grad_y, &poisoned(s), false);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}

#[test]
fn shape_mismatch_is_an_error() {
    let grad_x = poisoned(Shape::new(1, 2, 3, 4));
    let mut rec = Recorder::new(ctx());
    for bad in [
        Shape::new(1, 2, 6, 7),
        Shape::new(1, 3, 6, 8),
        Shape::new(2, 2, 6, 8),
    ] {
        let e = upsample_bilinear2x_backward(&mut rec, &poisoned(bad), &grad_x, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("upsample_bilinear2x_backward") && e.contains("[1, 2, 6, 8]"),
            "{e}"
        );
    }
    assert_eq!(rec.dispatch_count(), 0);
}
