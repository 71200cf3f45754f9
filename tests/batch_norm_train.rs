mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::gradcheck::format_table;
use i2uv::ops::batch_norm_train::{
    batch_norm_backward_ref, batch_norm_ref, gradcheck, BatchNormTrain, BnMode,
};
use i2uv::ops::conv2d::Activation;
use i2uv::{Recorder, Shape, Tensor};

/// The network's batch-norm epsilon, which the training op uses.
const EPS: f64 = i2uv::ops::batch_norm_train::BN_EPS as f64;

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

struct Layer {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    rm: Vec<f32>,
    rv: Vec<f32>,
}

fn layer(c: usize, r: &mut i2uv::cpu::Rng) -> Layer {
    let mut u = |lo: f32, hi: f32| (0..c).map(|_| r.uniform(lo, hi)).collect::<Vec<_>>();
    Layer {
        gamma: u(0.5, 1.5),
        beta: u(-0.5, 0.5),
        rm: u(-0.5, 0.5),
        rv: u(0.5, 2.0),
    }
}

fn bn(l: &Layer) -> BatchNormTrain {
    BatchNormTrain::new(ctx(), &l.gamma, &l.beta, &l.rm, &l.rv).unwrap()
}

/// x with per-channel offsets and scales.
fn input(shape: Shape, r: &mut i2uv::cpu::Rng) -> HostTensor {
    let mut x = random(shape, r);
    for (i, v) in x.data.iter_mut().enumerate() {
        let c = (i / shape.plane()) % shape.c;
        *v = *v * (0.5 + c as f32 * 0.3) + c as f32 * 0.4 - 1.0;
    }
    x
}

#[test]
fn every_gradcheck_row_passes() {
    let rows = gradcheck(ctx(), &mut rng(81)).unwrap();
    assert!(rows.len() >= 50);
    assert!(rows.iter().all(|r| r.passed()), "{}", format_table(&rows));
}

#[test]
fn running_stats_follow_pytorch() {
    // Hand-checked: one channel, values 1, 2, 3, 4 (N = 2, 1×2 planes). Batch mean 2.5, biased
    // var 1.25, unbiased 5/3. running_mean = 0.9·0 + 0.1·2.5, running_var = 0.9·1 + 0.1·5/3.
    let b = BatchNormTrain::new(ctx(), &[2.0], &[0.5], &[0.0], &[1.0]).unwrap();
    let shape = Shape::new(2, 1, 1, 2);
    let x = Tensor::from_data(ctx(), shape, &[1.0, 2.0, 3.0, 4.0], "x").unwrap();
    let y = poisoned(shape);
    let mut rec = Recorder::new(ctx());
    b.record_forward(&mut rec, BnMode::Train, &x, None, Activation::None, &y)
        .unwrap();
    rec.run().unwrap();
    let rm = b.running_mean.download(ctx()).unwrap();
    let rv = b.running_var.download(ctx()).unwrap();
    assert!((rm[0] - 0.25).abs() < 1e-6, "{rm:?}");
    assert!((rv[0] - (0.9 + 0.1 * 5.0 / 3.0)).abs() < 1e-6, "{rv:?}");
    let inv = 1.0 / (1.25f64 + 1e-5).sqrt();
    let want: Vec<f32> = [1.0, 2.0, 3.0, 4.0]
        .iter()
        .map(|v| ((v - 2.5) * inv * 2.0 + 0.5) as f32)
        .collect();
    assert_close("hand y", &y.download(ctx()).unwrap(), &want, 1e-6);
    assert_close(
        "saved mean",
        &b.saved_mean.download(ctx()).unwrap(),
        &[2.5],
        1e-7,
    );

    // Larger shapes, several segments per plane: GPU vs CPU reference; a frozen forward leaves
    // the statistics alone.
    let mut r = rng(82);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(3, 3, 100, 101),
        Shape::new(8, 16, 64, 64),
    ] {
        let l = layer(shape.c, &mut r);
        let b = bn(&l);
        let x = input(shape, &mut r);
        let want = batch_norm_ref(
            shape,
            BnMode::Train,
            &f64s(&x.data),
            &f64s(&l.gamma),
            &f64s(&l.beta),
            &f64s(&l.rm),
            &f64s(&l.rv),
            EPS,
            None,
            Activation::Relu,
        );
        let xt = upload(&x);
        let y = poisoned(shape);
        let mut rec = Recorder::new(ctx());
        b.record_forward(&mut rec, BnMode::Train, &xt, None, Activation::Relu, &y)
            .unwrap();
        rec.run().unwrap();
        let what = format!("train forward {shape}");
        assert_close(&what, &y.download(ctx()).unwrap(), &f32s(&want.y), 1e-5);
        let rm = b.running_mean.download(ctx()).unwrap();
        let rv = b.running_var.download(ctx()).unwrap();
        assert_close(&what, &rm, &f32s(&want.running_mean), 1e-5);
        assert_close(&what, &rv, &f32s(&want.running_var), 1e-5);
        assert_close(
            &what,
            &b.saved_invstd.download(ctx()).unwrap(),
            &f32s(&want.invstd),
            1e-5,
        );
        let mut rec = Recorder::new(ctx());
        b.record_forward(&mut rec, BnMode::Frozen, &xt, None, Activation::Relu, &y)
            .unwrap();
        rec.run().unwrap();
        assert_eq!(b.running_mean.download(ctx()).unwrap(), rm);
        assert_eq!(b.running_var.download(ctx()).unwrap(), rv);
        let frozen = batch_norm_ref(
            shape,
            BnMode::Frozen,
            &f64s(&x.data),
            &f64s(&l.gamma),
            &f64s(&l.beta),
            &f64s(&rm),
            &f64s(&rv),
            EPS,
            None,
            Activation::Relu,
        );
        assert_close(&what, &y.download(ctx()).unwrap(), &f32s(&frozen.y), 1e-5);
    }
}

#[test]
fn variance_survives_a_large_mean() {
    let mut r = rng(83);
    let shape = Shape::new(4, 2, 32, 32);
    let mut x = random(shape, &mut r);
    x.data.iter_mut().for_each(|v| *v = 1000.0 + 0.01 * *v);
    let b = BatchNormTrain::new(ctx(), &[1.0, 1.0], &[0.0, 0.0], &[0.0, 0.0], &[1.0, 1.0]).unwrap();
    let y = poisoned(shape);
    let mut rec = Recorder::new(ctx());
    b.record_forward(
        &mut rec,
        BnMode::Train,
        &upload(&x),
        None,
        Activation::None,
        &y,
    )
    .unwrap();
    rec.run().unwrap();
    let want = batch_norm_ref(
        shape,
        BnMode::Train,
        &f64s(&x.data),
        &[1.0, 1.0],
        &[0.0, 0.0],
        &[0.0, 0.0],
        &[1.0, 1.0],
        EPS,
        None,
        Activation::None,
    );
    // The f32 mean of values near 1000 is only good to ~3e-5 = 0.005 std here (PyTorch's f32
    // kernels share that limit); E[x²] − E[x]² in f32 would lose the variance entirely.
    assert_close(
        "large mean",
        &y.download(ctx()).unwrap(),
        &f32s(&want.y),
        5e-3,
    );
    assert_close(
        "large mean var",
        &b.running_var.download(ctx()).unwrap(),
        &f32s(&want.running_var),
        1e-4,
    );
}

/// Forward + backward on the GPU and the CPU, all outputs poisoned or preset, every variant.
#[test]
fn backward_odd_shapes_both_modes() {
    let mut r = rng(84);
    for shape in [
        Shape::new(2, 5, 13, 13),
        Shape::new(1, 3, 1, 7),
        Shape::new(2, 8, 70, 65),
        // Planes of a multiple of 4: the vec4 passes.
        Shape::new(2, 6, 16, 12),
    ] {
        for mode in [BnMode::Train, BnMode::Frozen] {
            for residual in [false, true] {
                for act in [Activation::None, Activation::Relu] {
                    for accumulate in [false, true] {
                        check_backward(shape, mode, residual, act, accumulate, &mut r);
                    }
                }
            }
        }
    }
}

fn check_backward(
    shape: Shape,
    mode: BnMode,
    residual: bool,
    act: Activation,
    accumulate: bool,
    r: &mut i2uv::cpu::Rng,
) {
    let what = format!("{mode:?} res={residual} {act:?} acc={accumulate} {shape}");
    let l = layer(shape.c, r);
    let b = bn(&l);
    let x = input(shape, r);
    let res = residual.then(|| random(shape, r));
    let gy = random(shape, r);
    let pshape = Shape::new(1, shape.c, 1, 1);
    let preset_x = random(shape, r);
    let preset_r = random(shape, r);
    let out = |preset: &HostTensor| {
        if accumulate {
            upload(preset)
        } else {
            poisoned(shape)
        }
    };
    let (xt, gyt) = (upload(&x), upload(&gy));
    let rt = res.as_ref().map(upload);
    let y = poisoned(shape);
    let gx = out(&preset_x);
    let gr = out(&preset_r);
    let gg = poisoned(pshape);
    let gb = poisoned(pshape);
    let mut rec = Recorder::new(ctx());
    b.record_forward(&mut rec, mode, &xt, rt.as_ref(), act, &y)
        .unwrap();
    b.record_backward(
        &mut rec,
        mode,
        &xt,
        &y,
        act,
        &gyt,
        &gx,
        accumulate,
        &gg,
        &gb,
        rt.as_ref().map(|_| (&gr, accumulate)),
    )
    .unwrap();
    rec.run().unwrap();
    let fwd = batch_norm_ref(
        shape,
        mode,
        &f64s(&x.data),
        &f64s(&l.gamma),
        &f64s(&l.beta),
        &f64s(&l.rm),
        &f64s(&l.rv),
        EPS,
        res.as_ref().map(|r| f64s(&r.data)).as_deref(),
        act,
    );
    // The CPU backward from the GPU's own y, so the ReLU mask is the same on both sides.
    let y_gpu = y.download(ctx()).unwrap();
    assert_close(&format!("{what} y"), &y_gpu, &f32s(&fwd.y), 1e-5);
    let bwd = batch_norm_backward_ref(
        shape,
        mode,
        &f64s(&x.data),
        &f64s(&l.gamma),
        &fwd.mean,
        &fwd.invstd,
        &f64s(&y_gpu),
        act,
        &f64s(&gy.data),
    );
    let plus = |a: &[f64], p: &HostTensor| -> Vec<f32> {
        a.iter()
            .zip(&p.data)
            .map(|(a, &b)| (a + if accumulate { b as f64 } else { 0.0 }) as f32)
            .collect()
    };
    assert_close(
        &format!("{what} grad_x"),
        &gx.download(ctx()).unwrap(),
        &plus(&bwd.grad_x, &preset_x),
        1e-4,
    );
    assert_close(
        &format!("{what} grad_gamma"),
        &gg.download(ctx()).unwrap(),
        &f32s(&bwd.grad_gamma),
        1e-4,
    );
    assert_close(
        &format!("{what} grad_beta"),
        &gb.download(ctx()).unwrap(),
        &f32s(&bwd.grad_beta),
        1e-4,
    );
    if residual {
        assert_close(
            &format!("{what} grad_residual"),
            &gr.download(ctx()).unwrap(),
            &plus(&bwd.grad_residual, &preset_r),
            1e-5,
        );
    }
}

#[test]
fn results_are_bit_identical_run_to_run() {
    let mut r = rng(85);
    let shape = Shape::new(4, 8, 48, 48);
    let l = layer(shape.c, &mut r);
    let x = upload(&input(shape, &mut r));
    let gy = upload(&random(shape, &mut r));
    let run = || {
        let b = bn(&l);
        let y = poisoned(shape);
        let gx = poisoned(shape);
        let pshape = Shape::new(1, shape.c, 1, 1);
        let (gg, gb) = (poisoned(pshape), poisoned(pshape));
        let mut rec = Recorder::new(ctx());
        b.record_forward(&mut rec, BnMode::Train, &x, None, Activation::Relu, &y)
            .unwrap();
        b.record_backward(
            &mut rec,
            BnMode::Train,
            &x,
            &y,
            Activation::Relu,
            &gy,
            &gx,
            false,
            &gg,
            &gb,
            None,
        )
        .unwrap();
        rec.run().unwrap();
        i2uv::gpu::download_many(ctx(), &[&y, &gx, &gg, &gb, &b.running_var]).unwrap()
    };
    let a = run();
    let b = run();
    for (u, v) in a.iter().zip(&b) {
        assert!(u.iter().zip(v).all(|(p, q)| p.to_bits() == q.to_bits()));
    }
}

#[test]
fn bad_shapes_are_errors() {
    let mut r = rng(86);
    let e = BatchNormTrain::new(ctx(), &[1.0, 2.0], &[0.0], &[0.0, 0.0], &[1.0, 1.0]);
    assert!(e.is_err());
    assert!(BatchNormTrain::new(ctx(), &[], &[], &[], &[]).is_err());
    let l = layer(3, &mut r);
    let b = bn(&l);
    let s = Shape::new(2, 3, 4, 4);
    let x = upload(&random(s, &mut r));
    let wrong_c = upload(&random(Shape::new(2, 4, 4, 4), &mut r));
    let other = poisoned(Shape::new(2, 3, 4, 5));
    let y = poisoned(s);
    let p = poisoned(Shape::new(1, 3, 1, 1));
    let p_bad = poisoned(Shape::new(1, 4, 1, 1));
    let mut rec = Recorder::new(ctx());
    let a = Activation::Relu;
    let e = b
        .record_forward(
            &mut rec,
            BnMode::Train,
            &wrong_c,
            None,
            a,
            &poisoned(wrong_c.shape()),
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("batch_norm_train") && e.contains("[2, 4, 4, 4]"),
        "{e}"
    );
    let e = b
        .record_forward(&mut rec, BnMode::Train, &x, None, a, &other)
        .unwrap_err()
        .to_string();
    assert!(e.contains("[2, 3, 4, 5]"), "{e}");
    assert!(b
        .record_forward(&mut rec, BnMode::Train, &x, Some(&other), a, &y)
        .is_err());
    // One value per channel cannot be batch-normalised in train mode (PyTorch raises too).
    let one = upload(&random(Shape::new(1, 3, 1, 1), &mut r));
    assert!(b
        .record_forward(
            &mut rec,
            BnMode::Train,
            &one,
            None,
            a,
            &poisoned(one.shape())
        )
        .is_err());
    let bw = |rec: &mut Recorder, gx: &Tensor, gg: &Tensor, gr: Option<(&Tensor, bool)>| {
        b.record_backward(rec, BnMode::Train, &x, &y, a, &x, gx, false, gg, &p, gr)
    };
    assert!(bw(&mut rec, &other, &p, None).is_err());
    assert!(bw(&mut rec, &poisoned(s), &p_bad, None).is_err());
    assert!(bw(&mut rec, &poisoned(s), &p, Some((&other, false))).is_err());
    assert_eq!(rec.dispatch_count(), 0);
}
