//! Conv training kernels: every gradient-check row, overwrite (NaN-poisoned outputs) and
//! accumulate modes at odd and even shapes, concatenated inputs, the forward after re-packing
//! changed weights, determinism, and the shape errors. `bench_conv2d_grad` (ignored) prints
//! GFLOP/s at the `small` configuration's sizes.

mod common;

use common::*;
use i2uv::cpu::Rng;
use i2uv::gradcheck::{format_table, GradCheckRow, GPU_TOLERANCE};
use i2uv::ops::conv2d::{conv2d_ref, Activation, Conv2dDesc, Method};
use i2uv::ops::conv2d_grad::{conv2d_backward_ref, gradcheck, TrainConv, WeightTile};
use i2uv::{Recorder, Shape, Tensor};

fn desc(cin: usize, cout: usize, kernel: usize, stride: usize, pad: usize) -> Conv2dDesc {
    Conv2dDesc {
        cin,
        cout,
        kernel,
        stride,
        pad,
    }
}

fn values(len: usize, rng: &mut Rng) -> Vec<f32> {
    (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn check(what: &str, got: &[f32], want: &[f64]) {
    let row = GradCheckRow::gpu(what, "", got, want);
    assert!(
        row.passed(),
        "{what}: rel {:.3e} max abs {:.3e} (tolerance {GPU_TOLERANCE})",
        row.rel,
        row.max_abs
    );
}

#[test]
fn gradcheck_rows_pass() {
    let rows = gradcheck(ctx(), &mut rng(601)).unwrap();
    println!("{}", format_table(&rows));
    assert!(rows.len() > 60, "{} rows", rows.len());
    let failed: Vec<_> = rows.iter().filter(|r| !r.passed()).collect();
    assert!(failed.is_empty(), "failed rows: {failed:#?}");
}

/// One layer with random weights and inputs: the host data and the GPU tensors.
struct Case {
    desc: Conv2dDesc,
    layer: TrainConv,
    shapes: Vec<Shape>,
    xs: Vec<Vec<f32>>,
    inputs: Vec<Tensor>,
    w: Vec<f32>,
    b: Vec<f32>,
}

fn case(
    desc: Conv2dDesc,
    split: &[usize],
    n: usize,
    hw: (usize, usize),
    bias: bool,
    act: Activation,
    rng: &mut Rng,
) -> Case {
    let k = desc.kernel;
    let w = values(desc.cout * desc.cin * k * k, rng);
    let b = values(desc.cout, rng);
    let layer = TrainConv::new(ctx(), desc, &w, bias.then_some(b.as_slice()), act).unwrap();
    let shapes: Vec<Shape> = split
        .iter()
        .map(|&c| Shape::new(n, c, hw.0, hw.1))
        .collect();
    let xs: Vec<Vec<f32>> = shapes.iter().map(|s| values(s.len(), rng)).collect();
    let inputs = xs
        .iter()
        .zip(&shapes)
        .map(|(x, s)| Tensor::from_data(ctx(), *s, x, "input").unwrap())
        .collect();
    Case {
        desc,
        layer,
        shapes,
        xs,
        inputs,
        w,
        b,
    }
}

impl Case {
    fn refs(&self) -> (Vec<Vec<f64>>, Vec<f64>) {
        (self.xs.iter().map(|x| f64s(x)).collect(), f64s(&self.w))
    }
}

/// Input gradients added to a random preset (accumulate) or written over NaN (overwrite), and
/// weight/bias gradients over NaN, against the f64 references.
fn backward_case(what: &str, c: &Case, accumulate: bool, rng: &mut Rng) {
    let out_shape = c.layer.output_shape(&c.shapes).unwrap();
    let g = values(out_shape.len(), rng);
    let grad_out = Tensor::from_data(ctx(), out_shape, &g, "grad_out").unwrap();
    let presets: Vec<Vec<f32>> = c.shapes.iter().map(|s| values(s.len(), rng)).collect();
    let dxs: Vec<Tensor> = c
        .shapes
        .iter()
        .zip(&presets)
        .map(|(s, p)| {
            if accumulate {
                Tensor::from_data(ctx(), *s, p, "preset grad").unwrap()
            } else {
                poisoned(*s)
            }
        })
        .collect();
    let has_bias = c.layer.bias.is_some();
    let dw = poisoned(c.layer.weight.shape());
    let db = poisoned(Shape::new(1, c.desc.cout, 1, 1));
    let mut rec = Recorder::new(ctx());
    let dxr: Vec<&Tensor> = dxs.iter().collect();
    let xr: Vec<&Tensor> = c.inputs.iter().collect();
    c.layer
        .record_backward_input(&mut rec, &grad_out, &dxr, accumulate)
        .unwrap();
    c.layer
        .record_backward_weight(&mut rec, &xr, &grad_out, &dw, has_bias.then_some(&db))
        .unwrap();
    rec.run().unwrap();

    let (xs, w) = c.refs();
    let refs: Vec<(&[f64], Shape)> = xs
        .iter()
        .zip(&c.shapes)
        .map(|(x, s)| (x.as_slice(), *s))
        .collect();
    let (want_dx, want_dw, want_db) = conv2d_backward_ref(c.desc, &refs, &w, &f64s(&g));
    for (i, t) in dxs.iter().enumerate() {
        let mut want = want_dx[i].clone();
        if accumulate {
            for (v, p) in want.iter_mut().zip(&presets[i]) {
                *v += *p as f64;
            }
        }
        check(
            &format!("{what} d_input{i}"),
            &t.download(ctx()).unwrap(),
            &want,
        );
    }
    check(
        &format!("{what} d_weight"),
        &dw.download(ctx()).unwrap(),
        &want_dw,
    );
    if has_bias {
        check(
            &format!("{what} d_bias"),
            &db.download(ctx()).unwrap(),
            &want_db,
        );
    }
}

#[test]
fn backward_overwrite_and_accumulate() {
    let mut r = rng(602);
    type Row<'a> = (
        &'a str,
        Conv2dDesc,
        &'a [usize],
        usize,
        (usize, usize),
        bool,
    );
    let cases: &[Row] = &[
        ("k3 s1 odd", desc(5, 7, 3, 1, 1), &[5], 2, (13, 13), true),
        ("k3 s2 odd", desc(5, 7, 3, 2, 1), &[5], 2, (13, 13), false),
        (
            "k3 s1 concat odd",
            desc(12, 6, 3, 1, 1),
            &[5, 4, 3],
            2,
            (13, 13),
            false,
        ),
        (
            "k3 s2 concat even",
            desc(12, 6, 3, 2, 1),
            &[5, 4, 3],
            2,
            (16, 16),
            true,
        ),
        (
            "k1 s2 even",
            desc(20, 12, 1, 2, 0),
            &[20],
            2,
            (16, 16),
            false,
        ),
        ("k1 s2 odd", desc(6, 9, 1, 2, 0), &[6], 2, (13, 11), true),
        (
            "k3 s1 real",
            desc(24, 20, 3, 1, 1),
            &[24],
            2,
            (32, 32),
            true,
        ),
        (
            "k3 s2 real",
            desc(24, 20, 3, 2, 1),
            &[24],
            2,
            (32, 32),
            false,
        ),
        ("k7 s2 stem", desc(3, 16, 7, 2, 3), &[3], 2, (32, 32), false),
        ("k9 srnet", desc(3, 10, 9, 1, 4), &[3], 1, (24, 20), true),
        ("k5 srnet", desc(10, 3, 5, 1, 2), &[10], 1, (20, 24), true),
        (
            "fuse concat real",
            desc(27, 8, 3, 1, 1),
            &[16, 8, 3],
            2,
            (32, 32),
            false,
        ),
    ];
    for &(what, d, split, n, hw, bias) in cases {
        let c = case(d, split, n, hw, bias, Activation::None, &mut r);
        backward_case(&format!("{what} overwrite"), &c, false, &mut r);
        backward_case(&format!("{what} accumulate"), &c, true, &mut r);
    }
}

/// The weight gradient however the rows are chunked: one chunk spanning every image (the 3×3
/// kernel's row queue refills at each image's first row), chunks that split images at odd
/// rows, one row per chunk; single and concatenated inputs, 3×3 and 1×1.
#[test]
fn weight_gradient_every_chunking() {
    let mut r = rng(606);
    type Row<'a> = (&'a str, Conv2dDesc, &'a [usize], (usize, usize));
    let cases: &[Row] = &[
        ("k3 s1", desc(6, 10, 3, 1, 1), &[6], (12, 8)),
        ("k3 s1 concat", desc(11, 9, 3, 1, 1), &[5, 4, 2], (8, 16)),
        // Odd rows (dw3w's last tile row half outside) and a half-empty last run of 8.
        ("k3 s1 odd rows", desc(7, 11, 3, 1, 1), &[7], (7, 12)),
        (
            "k3 s1 concat odd rows",
            desc(13, 6, 3, 1, 1),
            &[8, 5],
            (5, 4),
        ),
        ("k3 s2", desc(6, 10, 3, 2, 1), &[6], (16, 8)),
        ("k1 s1", desc(6, 10, 1, 1, 0), &[6], (8, 8)),
        // Input-channel blocks that fill subgroups of 8 (the default shares dy loads on lavapipe).
        ("k3 s1 32 channels", desc(32, 12, 3, 1, 1), &[32], (8, 8)),
        (
            "k3 s1 concat 64",
            desc(64, 6, 3, 1, 1),
            &[40, 16, 8],
            (8, 12),
        ),
        ("k3 s2 32 channels", desc(32, 10, 3, 2, 1), &[32], (12, 8)),
        ("k1 s2 32 channels", desc(32, 9, 1, 2, 0), &[32], (8, 8)),
        // Maps 4 wide: runs of 4 pixels.
        ("k3 s1 4x4", desc(36, 10, 3, 1, 1), &[36], (4, 4)),
        ("k3 s2 8x8", desc(64, 12, 3, 2, 1), &[64], (8, 8)),
    ];
    for &(what, d, split, hw) in cases {
        let c = case(d, split, 3, hw, false, Activation::None, &mut r);
        let out_shape = c.layer.output_shape(&c.shapes).unwrap();
        let g = values(out_shape.len(), &mut r);
        let grad_out = Tensor::from_data(ctx(), out_shape, &g, "grad_out").unwrap();
        let (xs, w) = c.refs();
        let refs: Vec<(&[f64], Shape)> = xs
            .iter()
            .zip(&c.shapes)
            .map(|(x, s)| (x.as_slice(), *s))
            .collect();
        let (_, want_dw, _) = conv2d_backward_ref(d, &refs, &w, &f64s(&g));
        let default = WeightTile::choose(ctx().profile, &d);
        // dw3 and dw3w (the Winograd domain) for the 3×3 stride-1 layers, whatever the profile.
        let winograd: &[bool] = if WeightTile::all_rows(&d) {
            &[false, true]
        } else {
            &[false]
        };
        let tiles = [1, 7, 1 << 20].into_iter().flat_map(|target| {
            [false, true].into_iter().flat_map(move |share| {
                winograd
                    .iter()
                    .map(move |&winograd| (target, share, winograd))
            })
        });
        for (target, share, winograd) in tiles {
            let tile = WeightTile {
                target,
                share,
                winograd,
                ..default
            };
            let layer = TrainConv::new(ctx(), d, &c.w, None, Activation::None)
                .unwrap()
                .with_weight_tile(tile)
                .unwrap();
            let dw = poisoned(layer.weight.shape());
            let mut rec = Recorder::new(ctx());
            let xr: Vec<&Tensor> = c.inputs.iter().collect();
            layer
                .record_backward_weight(&mut rec, &xr, &grad_out, &dw, None)
                .unwrap();
            rec.run().unwrap();
            check(
                &format!(
                    "{what} d_weight, target {target}, shared dy loads {share}, winograd {winograd}"
                ),
                &dw.download(ctx()).unwrap(),
                &want_dw,
            );
        }
    }
}

/// The forward as created and after re-packing new weights, and the input gradient, against
/// the references: 3 output channels (direct kernels), and 16 channels each way on 16×16 maps,
/// where lavapipe takes the Winograd kernel for the forward and for the input gradient (both
/// read the direct packing that `record_pack` writes on the GPU).
#[test]
fn forward_activations_and_repack() {
    let mut r = rng(603);
    let narrow = desc(12, 3, 3, 1, 1);
    let wide = desc(16, 16, 3, 1, 1);
    for (d, split, act, hw) in [
        (narrow, &[5, 4, 3], Activation::None, (13, 13)),
        (narrow, &[5, 4, 3], Activation::Relu, (16, 16)),
        (narrow, &[5, 4, 3], Activation::Sigmoid, (12, 12)),
        (wide, &[8, 5, 3], Activation::Relu, (16, 16)),
        (wide, &[8, 5, 3], Activation::Sigmoid, (16, 32)),
    ] {
        let c = case(d, split, 2, hw, true, act, &mut r);
        // The CPU profile's choice with subgroups of 8; the GPU profile keeps the direct kernel.
        let cpu_profile = ctx().profile == i2uv::gpu::KernelProfile::Cpu;
        if d.cout == 16 && cpu_profile && ctx().subgroup_size() == Some(8) {
            let x = c.shapes[0];
            assert_eq!(c.layer.forward_conv().launch_method(x), Method::Winograd);
            let dy = c.layer.output_shape(&c.shapes).unwrap();
            assert_eq!(
                c.layer.input_grad_conv().launch_method(dy),
                Method::Winograd
            );
        }
        let apply = |v: f64| match act {
            Activation::None => v,
            Activation::Relu => v.max(0.0),
            Activation::Sigmoid => 1.0 / (1.0 + (-v).exp()),
        };
        let out_shape = c.layer.output_shape(&c.shapes).unwrap();
        let xr: Vec<&Tensor> = c.inputs.iter().collect();
        let (xs, w) = c.refs();
        let refs: Vec<(&[f64], Shape)> = xs
            .iter()
            .zip(&c.shapes)
            .map(|(x, s)| (x.as_slice(), *s))
            .collect();
        // As created.
        let y = poisoned(out_shape);
        let mut rec = Recorder::new(ctx());
        c.layer.record_forward(&mut rec, &xr, &y).unwrap();
        rec.run().unwrap();
        let want: Vec<f64> = conv2d_ref(d, &refs, &w, Some(&f64s(&c.b)))
            .into_iter()
            .map(apply)
            .collect();
        check(
            &format!("forward {act:?}"),
            &y.download(ctx()).unwrap(),
            &want,
        );
        // New weights and bias written into the layer's tensors (as the optimiser does), then
        // one recording that packs and runs the forward and the input gradient.
        let w2 = values(c.w.len(), &mut r);
        let b2 = values(c.b.len(), &mut r);
        c.layer.weight.upload(ctx(), &w2).unwrap();
        c.layer.bias.as_ref().unwrap().upload(ctx(), &b2).unwrap();
        let g = values(out_shape.len(), &mut r);
        let grad_out = Tensor::from_data(ctx(), out_shape, &g, "grad_out").unwrap();
        let dxs: Vec<Tensor> = c.shapes.iter().map(|&s| poisoned(s)).collect();
        let dxr: Vec<&Tensor> = dxs.iter().collect();
        let y = poisoned(out_shape);
        let mut rec = Recorder::new(ctx());
        c.layer.record_pack(&mut rec).unwrap();
        c.layer.record_forward(&mut rec, &xr, &y).unwrap();
        c.layer
            .record_backward_input(&mut rec, &grad_out, &dxr, false)
            .unwrap();
        rec.run().unwrap();
        let w2d = f64s(&w2);
        let want: Vec<f64> = conv2d_ref(d, &refs, &w2d, Some(&f64s(&b2)))
            .into_iter()
            .map(apply)
            .collect();
        check(
            &format!("repacked forward {act:?}"),
            &y.download(ctx()).unwrap(),
            &want,
        );
        let (want_dx, _, _) = conv2d_backward_ref(d, &refs, &w2d, &f64s(&g));
        for (i, t) in dxs.iter().enumerate() {
            check(
                &format!("repacked d_input{i}"),
                &t.download(ctx()).unwrap(),
                &want_dx[i],
            );
        }
    }
}

/// Two runs give the same bits: the profile's kernels, and the 3×3 weight gradient by dw3 and
/// dw3w whatever the profile.
#[test]
fn backward_is_deterministic() {
    let mut r = rng(604);
    for (d, hw, winograd) in [
        (desc(16, 24, 3, 1, 1), (32, 32), None),
        (desc(16, 24, 3, 1, 1), (32, 32), Some(false)),
        (desc(16, 24, 3, 1, 1), (32, 32), Some(true)),
        (desc(40, 12, 3, 1, 1), (9, 16), Some(true)),
        (desc(16, 8, 3, 1, 1), (13, 13), None),
        (desc(3, 16, 7, 2, 3), (32, 32), None),
    ] {
        let mut c = case(d, &[d.cin], 2, hw, true, Activation::None, &mut r);
        if let Some(winograd) = winograd {
            let tile = WeightTile {
                winograd,
                ..WeightTile::choose(ctx().profile, &d)
            };
            c.layer = c.layer.with_weight_tile(tile).unwrap();
        }
        let out_shape = c.layer.output_shape(&c.shapes).unwrap();
        let grad_out =
            Tensor::from_data(ctx(), out_shape, &values(out_shape.len(), &mut r), "g").unwrap();
        let run = || {
            let dx = poisoned(c.shapes[0]);
            let dw = poisoned(c.layer.weight.shape());
            let db = poisoned(Shape::new(1, d.cout, 1, 1));
            let mut rec = Recorder::new(ctx());
            c.layer
                .record_backward_input(&mut rec, &grad_out, &[&dx], false)
                .unwrap();
            c.layer
                .record_backward_weight(&mut rec, &[&c.inputs[0]], &grad_out, &dw, Some(&db))
                .unwrap();
            rec.run().unwrap();
            [dx, dw, db].map(|t| t.download(ctx()).unwrap())
        };
        let (a, b) = (run(), run());
        for (x, y) in a.iter().zip(&b) {
            let same = x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
            assert!(same, "{d:?}: two runs differ");
        }
    }
}

#[test]
fn bad_shapes_are_errors() {
    let mut r = rng(605);
    let d = desc(8, 4, 3, 1, 1);
    let w = values(4 * 8 * 9, &mut r);
    // Construction.
    assert!(TrainConv::new(ctx(), d, &w[1..], None, Activation::None).is_err());
    assert!(TrainConv::new(ctx(), d, &w, Some(&[1.0; 3]), Activation::None).is_err());
    assert!(TrainConv::new(ctx(), desc(8, 4, 3, 3, 1), &w, None, Activation::None).is_err());
    assert!(TrainConv::new(ctx(), desc(8, 4, 3, 1, 3), &w, None, Activation::None).is_err());
    let layer = TrainConv::new(ctx(), d, &w, None, Activation::None).unwrap();
    let x = poisoned(Shape::new(2, 8, 8, 8));
    let x5 = poisoned(Shape::new(2, 5, 8, 8));
    let x3 = poisoned(Shape::new(2, 3, 8, 8));
    let x3b = poisoned(Shape::new(2, 3, 9, 8));
    let g = poisoned(Shape::new(2, 4, 8, 8));
    let g_bad = poisoned(Shape::new(2, 4, 7, 8));
    let dw = poisoned(layer.weight.shape());
    let dw_bad = poisoned(Shape::new(4, 8, 3, 2));
    let db = poisoned(Shape::new(1, 4, 1, 1));
    let mut rec = Recorder::new(ctx());
    let err = |r: i2uv::Result<()>| r.unwrap_err().to_string();
    // Forward: channels, N/H/W mismatch, output shape, no input.
    assert!(err(layer.record_forward(&mut rec, &[&x5], &g)).contains("channels"));
    assert!(!err(layer.record_forward(&mut rec, &[&x5, &x3b], &g)).is_empty());
    assert!(!err(layer.record_forward(&mut rec, &[&x], &g_bad)).is_empty());
    assert!(!err(layer.record_forward(&mut rec, &[], &g)).is_empty());
    // Backward input: wrong grad_out, wrong split, aliasing.
    assert!(err(layer.record_backward_input(&mut rec, &g_bad, &[&x], false)).contains("grad_out"));
    assert!(!err(layer.record_backward_input(&mut rec, &g, &[&x5, &x5], false)).is_empty());
    assert!(!err(layer.record_backward_input(&mut rec, &g, &[&x5, &x3b], true)).is_empty());
    // Backward weight: wrong grad_out, grad_weight size, a bias gradient without bias.
    assert!(!err(layer.record_backward_weight(&mut rec, &[&x], &g_bad, &dw, None)).is_empty());
    assert!(
        err(layer.record_backward_weight(&mut rec, &[&x], &g, &dw_bad, None))
            .contains("grad_weight")
    );
    assert!(
        err(layer.record_backward_weight(&mut rec, &[&x], &g, &dw, Some(&db))).contains("bias")
    );
    // The valid calls still record.
    layer
        .record_backward_input(&mut rec, &g, &[&x5, &x3], true)
        .unwrap();
    layer
        .record_backward_weight(&mut rec, &[&x5, &x3], &g, &dw, None)
        .unwrap();
}

/// GFLOP/s (2 · MACs per pass) of forward, backward-input and backward-weight at the `small`
/// configuration's sizes, batch 8: median of 5 runs after a warm-up. Run with
/// `cargo test --release --test conv2d_grad -- --ignored --nocapture`.
#[test]
#[ignore]
fn bench_conv2d_grad() {
    let mut r = rng(606);
    let cases: &[(&str, Conv2dDesc, &[usize], usize)] = &[
        ("layer1 3x3 64->64 @32", desc(64, 64, 3, 1, 1), &[64], 32),
        (
            "layer2 3x3 128->128 @16",
            desc(128, 128, 3, 1, 1),
            &[128],
            16,
        ),
        ("layer3 3x3 256->256 @8", desc(256, 256, 3, 1, 1), &[256], 8),
        ("layer4 3x3 512->512 @4", desc(512, 512, 3, 1, 1), &[512], 4),
        (
            "layer4.0 3x3 s2 256->512 @8",
            desc(256, 512, 3, 2, 1),
            &[256],
            8,
        ),
        ("stem 7x7 s2 3->64 @128", desc(3, 64, 7, 2, 3), &[3], 128),
        (
            "layer2.0 3x3 s2 64->128 @32",
            desc(64, 128, 3, 2, 1),
            &[64],
            32,
        ),
        (
            "fuse1 3x3 (32+16+3)->16 @64",
            desc(51, 16, 3, 1, 1),
            &[32, 16, 3],
            64,
        ),
        (
            "fuse2 3x3 (64+32+3)->32 @32",
            desc(99, 32, 3, 1, 1),
            &[64, 32, 3],
            32,
        ),
        (
            "fuse0 3x3 (16+8+3)->8 @128",
            desc(27, 8, 3, 1, 1),
            &[16, 8, 3],
            128,
        ),
        ("srnet 9x9 3->32 @128", desc(3, 32, 9, 1, 4), &[3], 128),
        ("srnet 5x5 32->16 @128", desc(32, 16, 5, 1, 2), &[32], 128),
    ];
    let only = std::env::var("I2UV_BENCH_ONLY").unwrap_or_default();
    for &(name, d, split, hw) in cases {
        if !name.contains(only.as_str()) {
            continue;
        }
        let mut c = case(d, split, 8, (hw, hw), false, Activation::None, &mut r);
        // I2UV_DW_TILE=co,ci,wg,target[,share[,winograd]] overrides the weight-gradient block.
        if let Ok(spec) = std::env::var("I2UV_DW_TILE") {
            let v: Vec<usize> = spec.split(',').map(|x| x.parse().unwrap()).collect();
            let tile = WeightTile {
                co: v[0].min(d.cout),
                ci: v[1].min(d.cin),
                wg: v[2] as u32,
                target: v[3],
                share: v.get(4).is_some_and(|&x| x != 0),
                winograd: v.get(5).is_some_and(|&x| x != 0),
            };
            c.layer = c.layer.with_weight_tile(tile).unwrap();
        }
        // I2UV_DW_WINOGRAD=0|1 overrides only the choice between dw3 and dw3w (A/B timing).
        if let Ok(v) = std::env::var("I2UV_DW_WINOGRAD") {
            let tile = WeightTile {
                winograd: v != "0",
                ..WeightTile::choose(ctx().profile, &d)
            };
            c.layer = c.layer.with_weight_tile(tile).unwrap();
        }
        let out_shape = c.layer.output_shape(&c.shapes).unwrap();
        let grad_out =
            Tensor::from_data(ctx(), out_shape, &values(out_shape.len(), &mut r), "g").unwrap();
        let y = Tensor::empty(ctx(), out_shape, "y").unwrap();
        let dxs: Vec<Tensor> = c
            .shapes
            .iter()
            .map(|&s| Tensor::empty(ctx(), s, "dx").unwrap())
            .collect();
        let dw = Tensor::empty(ctx(), c.layer.weight.shape(), "dw").unwrap();
        let xr: Vec<&Tensor> = c.inputs.iter().collect();
        let dxr: Vec<&Tensor> = dxs.iter().collect();
        let flops = 2.0 * d.macs(8, hw, hw) as f64;
        let mut line = format!("{name:<32}");
        for pass in ["forward", "backward_input", "backward_weight"] {
            let mut rec = Recorder::new(ctx());
            match pass {
                "forward" => c.layer.record_forward(&mut rec, &xr, &y).unwrap(),
                "backward_input" => c
                    .layer
                    .record_backward_input(&mut rec, &grad_out, &dxr, false)
                    .unwrap(),
                _ => c
                    .layer
                    .record_backward_weight(&mut rec, &xr, &grad_out, &dw, None)
                    .unwrap(),
            }
            let recording = rec.finish().unwrap();
            recording.run(ctx()).unwrap();
            let mut times: Vec<f64> = (0..5)
                .map(|_| {
                    let t = std::time::Instant::now();
                    recording.run(ctx()).unwrap();
                    t.elapsed().as_secs_f64()
                })
                .collect();
            times.sort_by(f64::total_cmp);
            let (t, best) = (times[2], times[0]);
            // I2UV_BENCH_PROFILE=1 also lists each dispatch's time.
            if std::env::var("I2UV_BENCH_PROFILE").is_ok() {
                for d in recording.profile(ctx()).unwrap() {
                    println!("    {pass} {}::{} {:.2} ms", d.file, d.entry, d.ms);
                }
            }
            line.push_str(&format!(
                "  {pass} {:7.2} ms {:5.1} GFLOP/s (best {:5.1})",
                t * 1e3,
                flops / t * 1e-9,
                flops / best * 1e-9
            ));
        }
        println!("{line}");
    }
}
