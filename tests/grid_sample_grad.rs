mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::ops::grid_sample::grid_sample_uv;
use i2uv::ops::grid_sample_grad::{
    gradcheck, grid_sample_uv_backward, grid_sample_uv_backward_ref,
};
use i2uv::{Recorder, Shape, Tensor};

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn out_shape(f: Shape, g: Shape) -> Shape {
    Shape::new(f.n, f.c, g.h, g.w)
}

/// UV values uniform in [−0.1, 1.1], with a sprinkling of exact 0s and 1s (the GPU and the CPU
/// reference take the same one-sided derivative there).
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

/// Runs the backward into the given gradient tensors and downloads both.
fn run(
    features: &HostTensor,
    uv: &HostTensor,
    grad_out: &HostTensor,
    (gf, acc_f): (&Tensor, bool),
    (guv, acc_uv): (&Tensor, bool),
) -> (Vec<f32>, Vec<f32>) {
    let mut rec = Recorder::new(ctx());
    grid_sample_uv_backward(
        &mut rec,
        &upload(features),
        &upload(uv),
        &upload(grad_out),
        gf,
        acc_f,
        guv,
        acc_uv,
    )
    .unwrap();
    rec.run().unwrap();
    (gf.download(ctx()).unwrap(), guv.download(ctx()).unwrap())
}

const CASES: [(Shape, Shape); 8] = [
    (Shape::new(2, 5, 13, 13), Shape::new(2, 3, 13, 13)),
    (Shape::new(2, 7, 9, 14), Shape::new(2, 2, 6, 17)),
    (Shape::new(1, 37, 8, 8), Shape::new(1, 3, 16, 16)),
    (Shape::new(2, 3, 16, 16), Shape::new(2, 3, 8, 8)),
    (Shape::new(1, 4, 1, 1), Shape::new(1, 2, 5, 3)),
    (Shape::new(1, 3, 1, 7), Shape::new(1, 4, 4, 4)),
    (Shape::new(2, 6, 5, 5), Shape::new(2, 3, 1, 1)),
    (Shape::new(2, 32, 32, 32), Shape::new(2, 3, 32, 32)),
];

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

#[test]
fn gradcheck_rows_pass() {
    let rows = gradcheck(ctx(), &mut rng(71)).unwrap();
    assert!(rows.len() >= 16);
    for r in &rows {
        assert!(r.passed(), "{r:?}");
    }
}

#[test]
fn backward_matches_reference_overwrite_and_accumulate() {
    let mut r = rng(72);
    for (fs, gs) in CASES {
        let features = random(fs, &mut r);
        let uv = uv_map(gs, &mut r);
        let grad_out = random(out_shape(fs, gs), &mut r);
        let (want_f, want_uv) = grid_sample_uv_backward_ref(
            fs,
            &widen(&features.data),
            gs,
            &widen(&uv.data),
            &widen(&grad_out.data),
        );
        let what = format!("features {fs} at {gs}");

        let (gf, guv) = run(
            &features,
            &uv,
            &grad_out,
            (&poisoned(fs), false),
            (&poisoned(gs), false),
        );
        assert_close(&format!("d_features {what}"), &gf, &f32s(&want_f), 1e-5);
        assert_close(&format!("d_uv {what}"), &guv, &f32s(&want_uv), 1e-5);
        // Channels ≥ 2 are exactly zero.
        for n in 0..gs.n {
            for ch in 2..gs.c {
                let plane = (n * gs.c + ch) * gs.plane();
                assert!(guv[plane..plane + gs.plane()].iter().all(|&v| v == 0.0));
            }
        }

        // Accumulating, each flag alone: the other gradient is overwritten.
        let (pre_f, pre_uv) = (random(fs, &mut r), random(gs, &mut r));
        let plus = |pre: &[f32], g: &[f64]| -> Vec<f32> {
            pre.iter()
                .zip(g)
                .map(|(&p, &g)| (p as f64 + g) as f32)
                .collect()
        };
        let (gf, guv) = run(
            &features,
            &uv,
            &grad_out,
            (&upload(&pre_f), true),
            (&poisoned(gs), false),
        );
        assert_close(
            &format!("d_features acc {what}"),
            &gf,
            &plus(&pre_f.data, &want_f),
            1e-5,
        );
        assert_close(&format!("d_uv {what}"), &guv, &f32s(&want_uv), 1e-5);
        let (gf, guv) = run(
            &features,
            &uv,
            &grad_out,
            (&poisoned(fs), false),
            (&upload(&pre_uv), true),
        );
        assert_close(&format!("d_features {what}"), &gf, &f32s(&want_f), 1e-5);
        // Channels ≥ 2 stay as they were (their reference gradient is 0).
        assert_close(
            &format!("d_uv acc {what}"),
            &guv,
            &plus(&pre_uv.data, &want_uv),
            1e-5,
        );
        for n in 0..gs.n {
            for ch in 2..gs.c {
                let plane = (n * gs.c + ch) * gs.plane();
                assert_eq!(
                    guv[plane..plane + gs.plane()],
                    pre_uv.data[plane..plane + gs.plane()]
                );
            }
        }
    }
}

#[test]
fn adjoint_of_the_gpu_forward() {
    // The sampling is linear in the features: ⟨GS(F), g⟩ = ⟨F, GSᵀ(g)⟩ with the real forward.
    let mut r = rng(73);
    let (fs, gs) = (Shape::new(2, 9, 12, 10), Shape::new(2, 3, 7, 9));
    let features = random(fs, &mut r);
    let uv = uv_map(gs, &mut r);
    let g = random(out_shape(fs, gs), &mut r);
    let (out, gf, guv) = (poisoned(out_shape(fs, gs)), poisoned(fs), poisoned(gs));
    let (tf, tuv) = (upload(&features), upload(&uv));
    let mut rec = Recorder::new(ctx());
    grid_sample_uv(&mut rec, &tf, &tuv, &out).unwrap();
    grid_sample_uv_backward(&mut rec, &tf, &tuv, &upload(&g), &gf, false, &guv, false).unwrap();
    rec.run().unwrap();
    let dot =
        |a: &[f32], b: &[f32]| -> f64 { a.iter().zip(b).map(|(&a, &b)| a as f64 * b as f64).sum() };
    let lhs = dot(&out.download(ctx()).unwrap(), &g.data);
    let rhs = dot(&features.data, &gf.download(ctx()).unwrap());
    assert!(
        (lhs - rhs).abs() <= 1e-5 * lhs.abs().max(1.0),
        "{lhs} vs {rhs}"
    );
}

#[test]
fn bit_identical_runs() {
    let mut r = rng(74);
    // Many grid pixels landing in few feature texels: long scatter chains into the same element.
    let (fs, gs) = (Shape::new(2, 5, 3, 3), Shape::new(2, 3, 13, 13));
    let features = random(fs, &mut r);
    let uv = uv_map(gs, &mut r);
    let g = random(out_shape(fs, gs), &mut r);
    let a = run(
        &features,
        &uv,
        &g,
        (&poisoned(fs), false),
        (&poisoned(gs), false),
    );
    let b = run(
        &features,
        &uv,
        &g,
        (&poisoned(fs), false),
        (&poisoned(gs), false),
    );
    let same = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(x, y)| x.to_bits() == y.to_bits());
    assert!(same(&a.0, &b.0) && same(&a.1, &b.1));
}

#[test]
fn far_outside_gives_zero_gradients() {
    let mut r = rng(75);
    let fs = Shape::new(1, 3, 6, 6);
    let gs = Shape::new(1, 2, 2, 2);
    let features = random(fs, &mut r);
    // x or y wholly outside (beyond one pixel of the border), or huge.
    let uv = HostTensor::new(gs, vec![-1e9, 1e9, -0.5, 0.5, 1e9, 0.5, 0.5, 1.5]);
    let g = random(out_shape(fs, gs), &mut r);
    let (gf, guv) = run(
        &features,
        &uv,
        &g,
        (&poisoned(fs), false),
        (&poisoned(gs), false),
    );
    assert!(gf.iter().all(|&v| v == 0.0), "{gf:?}");
    assert!(guv.iter().all(|&v| v == 0.0), "{guv:?}");
}

#[test]
fn hand_checked() {
    // features[0, 0, y, x] = 4y + x on a 3×4 map, sampled at x 1.5, y 1 (uv 0.5, 0.5): the map is
    // linear, so dOut/dix = 1 and dOut/diy = 4, i.e. duv0 = 3·g and duv1 = 2·4·g.
    let fs = Shape::new(1, 1, 3, 4);
    let features = HostTensor::new(fs, (0..12).map(|i| i as f32).collect());
    let gs = Shape::new(1, 2, 1, 1);
    let uv = HostTensor::new(gs, vec![0.5, 0.75]);
    // y = 1.5 now: corners (1,1), (2,1), (1,2), (2,2), each weight 1/4.
    let g = HostTensor::new(Shape::new(1, 1, 1, 1), vec![2.0]);
    let (gf, guv) = run(
        &features,
        &uv,
        &g,
        (&poisoned(fs), false),
        (&poisoned(gs), false),
    );
    let mut want_f = vec![0.0; 12];
    for at in [5, 6, 9, 10] {
        want_f[at] = 0.5;
    }
    assert_close("hand d_features", &gf, &want_f, 1e-6);
    assert_close("hand d_uv", &guv, &[3.0 * 2.0, 2.0 * 4.0 * 2.0], 1e-6);
    // Half outside: x −0.5 (uv −1/6) on row 0 reads only column 0 with weight 1/2.
    let uv = HostTensor::new(gs, vec![-1.0 / 6.0, 0.0]);
    let (gf, guv) = run(
        &features,
        &uv,
        &g,
        (&poisoned(fs), false),
        (&poisoned(gs), false),
    );
    let mut want_f = vec![0.0; 12];
    want_f[0] = 1.0;
    assert_close("half outside d_features", &gf, &want_f, 1e-6);
    // dOut/dix = F[0, 0] − 0 (the outside corner reads 0) = 0, dOut/diy = (F[1,0]·½ − F[0,0]·½) = 2.
    assert_close("half outside d_uv", &guv, &[0.0, 2.0 * 2.0 * 2.0], 1e-6);
}

#[test]
fn shape_mismatch_is_an_error() {
    let mut r = rng(76);
    let fs = Shape::new(2, 4, 6, 6);
    let gs = Shape::new(2, 3, 5, 7);
    let f = upload(&random(fs, &mut r));
    let uv = upload(&random(gs, &mut r));
    let go = upload(&random(out_shape(fs, gs), &mut r));
    let (gf, guv) = (poisoned(fs), poisoned(gs));
    let mut rec = Recorder::new(ctx());
    let mut msg = |f: &Tensor, uv: &Tensor, go: &Tensor, gf: &Tensor, guv: &Tensor| {
        grid_sample_uv_backward(&mut rec, f, uv, go, gf, false, guv, true)
            .unwrap_err()
            .to_string()
    };
    let e = msg(&f, &uv, &poisoned(Shape::new(2, 4, 6, 6)), &gf, &guv);
    assert!(
        e.contains("grid_sample_uv_backward") && e.contains("[2, 4, 5, 7]"),
        "{e}"
    );
    let e = msg(&f, &uv, &go, &poisoned(Shape::new(2, 4, 6, 5)), &guv);
    assert!(
        e.contains("feature gradient") && e.contains("[2, 4, 6, 6]"),
        "{e}"
    );
    let e = msg(&f, &uv, &go, &gf, &poisoned(Shape::new(2, 2, 5, 7)));
    assert!(
        e.contains("uv gradient") && e.contains("[2, 3, 5, 7]"),
        "{e}"
    );
    let uv1 = upload(&random(Shape::new(2, 1, 5, 7), &mut r));
    let e = msg(&f, &uv1, &go, &gf, &poisoned(Shape::new(2, 1, 5, 7)));
    assert!(e.contains("2 channels"), "{e}");
    let uvb = upload(&random(Shape::new(1, 3, 5, 7), &mut r));
    let e = msg(&f, &uvb, &go, &gf, &poisoned(Shape::new(1, 3, 5, 7)));
    assert!(e.contains("batch"), "{e}");
    assert_eq!(rec.dispatch_count(), 0);
}
