//! The conv kernels against the f64 CPU reference: every kernel size and stride, odd shapes (the
//! generic kernel), concatenated inputs, the epilogue (bias, folded BN, residual, activations),
//! every register-block shape, and the shape errors.

mod common;

use common::*;
use i2uv::cpu::{HostTensor, Rng};
use i2uv::ops::activation_grad::activation_value;
use i2uv::ops::conv2d::{
    conv2d_ref, Activation, Conv2d, Conv2dDesc, Conv2dParams, Method, Tile, WINOGRAD_TILE,
};
use i2uv::{Recorder, Shape};

const TOLERANCE: f64 = 1e-4;

fn desc(cin: usize, cout: usize, kernel: usize, stride: usize) -> Conv2dDesc {
    Conv2dDesc {
        cin,
        cout,
        kernel,
        stride,
        pad: kernel / 2,
    }
}

/// Random weights scaled like a real layer, and a random folded-BN epilogue.
fn folded(desc: Conv2dDesc, activation: Activation, rng: &mut Rng) -> Conv2dParams {
    let bound = 1.0 / ((desc.cin * desc.kernel * desc.kernel) as f32).sqrt();
    Conv2dParams {
        desc,
        weight: HostTensor::uniform(
            Shape::new(desc.cout, desc.cin, desc.kernel, desc.kernel),
            -bound,
            bound,
            rng,
        )
        .data,
        scale: (0..desc.cout).map(|_| rng.uniform(0.5, 1.5)).collect(),
        shift: (0..desc.cout).map(|_| rng.uniform(-0.5, 0.5)).collect(),
        activation,
    }
}

/// The input of a test conv: batch `n`, channels split over tensors as `split`, H×W = `hw`.
struct Input<'a> {
    n: usize,
    split: &'a [usize],
    hw: (usize, usize),
}

fn input(n: usize, split: &[usize], hw: (usize, usize)) -> Input<'_> {
    Input { n, split, hw }
}

/// What the layer computes, by the f64 reference: the conv, then the epilogue
/// `act(acc·scale + shift (+ residual))`.
fn reference(
    inputs: &[&HostTensor],
    params: &Conv2dParams,
    residual: Option<&HostTensor>,
) -> HostTensor {
    let d = params.desc;
    let wide: Vec<Vec<f64>> = inputs.iter().map(|t| t.to_f64()).collect();
    let refs: Vec<(&[f64], Shape)> = wide
        .iter()
        .zip(inputs)
        .map(|(v, t)| (v.as_slice(), t.shape))
        .collect();
    let weight: Vec<f64> = params.weight.iter().map(|&v| v as f64).collect();
    let acc = conv2d_ref(d, &refs, &weight, None);
    let first = inputs[0].shape;
    let (oh, ow) = d.output_hw(first.h, first.w);
    let res = residual.map(HostTensor::to_f64);
    let y: Vec<f64> = acc
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let co = (i / (oh * ow)) % d.cout;
            let r = res.as_ref().map_or(0.0, |r| r[i]);
            let v = a * params.scale[co] as f64 + params.shift[co] as f64 + r;
            activation_value(params.activation, v)
        })
        .collect();
    HostTensor::from_f64(Shape::new(first.n, d.cout, oh, ow), &y)
}

/// One conv on the GPU against the reference, with the layer's default tile or `tile`.
fn check(
    what: &str,
    params: &Conv2dParams,
    x: Input,
    residual: bool,
    tile: Option<Tile>,
    rng: &mut Rng,
) {
    let layer = match tile {
        Some(t) => Conv2d::with_tile(ctx(), params, t),
        None => Conv2d::new(ctx(), params),
    }
    .unwrap();
    compare(what, &layer, params, x, residual, rng);
}

/// The GPU layer (built from `params`) against the reference.
fn compare(
    what: &str,
    layer: &Conv2d,
    params: &Conv2dParams,
    x: Input,
    residual: bool,
    rng: &mut Rng,
) {
    let Input { n, split, hw } = x;
    let hosts: Vec<HostTensor> = split
        .iter()
        .map(|&c| random(Shape::new(n, c, hw.0, hw.1), rng))
        .collect();
    let inputs: Vec<_> = hosts.iter().map(upload).collect();
    let shapes: Vec<Shape> = inputs.iter().map(|t| t.shape()).collect();
    let out_shape = layer.output_shape(&shapes).unwrap();
    let res_host = residual.then(|| random(out_shape, rng));
    let res = res_host.as_ref().map(upload);
    let out = poisoned(out_shape);
    let mut rec = Recorder::new(ctx());
    let refs: Vec<_> = inputs.iter().collect();
    layer.record(&mut rec, &refs, res.as_ref(), &out).unwrap();
    rec.run().unwrap();
    let got = out.download(ctx()).unwrap();
    let host_refs: Vec<&HostTensor> = hosts.iter().collect();
    let want = reference(&host_refs, params, res_host.as_ref());
    assert_eq!(want.shape, out_shape, "{what}");
    let path = if layer.is_fast_path(shapes[0]) {
        "fast"
    } else {
        "generic"
    };
    assert_close(
        &format!(
            "{what} ({path} path, {:?}, tile {:?})",
            layer.method(),
            layer.tile()
        ),
        &got,
        &want.data,
        TOLERANCE,
    );
}

// Each distinct (kernel, stride, channel block, epilogue) is one pipeline, and lavapipe takes
// about a second to compile one, so the cases below reuse the epilogues of the kernel sweep
// wherever the point of the case allows it: k = 3 with ReLU and no residual most of all.

/// The epilogue the kernel sweep uses for kernel size k: (activation, residual).
fn sweep_epilogue(k: usize) -> (Activation, bool) {
    match k {
        3 | 9 => (Activation::Relu, false),
        5 => (Activation::Sigmoid, true),
        _ => (Activation::None, false),
    }
}

fn kernel_sweep(stride: usize, seed: u64) {
    let mut r = rng(seed);
    for k in [1, 3, 5, 7, 9] {
        // Non-square, widths multiples of 4 (the vectorised kernel), 16 output channels.
        let d = desc(6, 16, k, stride);
        let (act, residual) = sweep_epilogue(k);
        let p = folded(d, act, &mut r);
        let what = format!("{d:?} {act:?}");
        check(&what, &p, input(1, &[6], (12, 20)), residual, None, &mut r);
    }
}

#[test]
fn every_kernel_size_stride_1() {
    kernel_sweep(1, 1);
}

#[test]
fn every_kernel_size_stride_2() {
    kernel_sweep(2, 2);
}

#[test]
fn odd_shapes_take_the_generic_kernel() {
    let mut r = rng(3);
    // C = 5, H = W = 13, batch 2, 3 and 7 output channels, kernels 1, 3 and 5, strides 1 and 2.
    for (k, s, cout) in [(3, 1, 3), (1, 1, 7), (5, 2, 3), (3, 2, 7)] {
        let d = desc(5, cout, k, s);
        let p = folded(d, Activation::Relu, &mut r);
        check(
            &format!("{d:?}"),
            &p,
            input(2, &[5], (13, 13)),
            false,
            None,
            &mut r,
        );
    }
    // Width a multiple of 4 but an output width that is not (stride 2 of 12 is 6).
    let d = desc(5, 7, 3, 2);
    let p = folded(d, Activation::Relu, &mut r);
    check("ow = 6", &p, input(2, &[5], (13, 12)), false, None, &mut r);
}

#[test]
fn odd_channel_counts_on_the_fast_kernel() {
    let mut r = rng(4);
    // Batch 2, odd channel counts, 3, 7 and 13 output channels (partial channel blocks).
    for (cin, cout, k, s) in [(5, 3, 3, 1), (5, 7, 3, 1), (13, 13, 3, 2), (3, 13, 1, 1)] {
        let d = desc(cin, cout, k, s);
        let (act, residual) = sweep_epilogue(k);
        let p = folded(d, act, &mut r);
        check(
            &format!("{d:?}"),
            &p,
            input(2, &[cin], (12, 16)),
            residual,
            None,
            &mut r,
        );
    }
    // More rows than a block and more columns than a run of 8, not multiples of either.
    let d = desc(5, 16, 3, 1);
    let p = folded(d, Activation::Relu, &mut r);
    check("18×28", &p, input(1, &[5], (18, 28)), false, None, &mut r);
}

#[test]
fn bias_folded_bn_residual_and_activations() {
    let mut r = rng(5);
    let d = desc(8, 16, 3, 1);
    let bound = 1.0 / (d.cin as f32 * 9.0).sqrt();
    let weight = HostTensor::uniform(Shape::new(16, 8, 3, 3), -bound, bound, &mut r).data;
    let bias: Vec<f32> = (0..16).map(|_| r.uniform(-1.0, 1.0)).collect();
    let with_bias = Conv2dParams::with_bias(d, weight.clone(), Some(bias), Activation::None);
    assert!(with_bias.scale.iter().all(|&s| s == 1.0));
    check(
        "bias",
        &with_bias,
        input(2, &[8], (8, 16)),
        false,
        None,
        &mut r,
    );
    let no_bias = Conv2dParams::with_bias(d, weight, None, Activation::Relu);
    assert!(no_bias.shift.iter().all(|&s| s == 0.0));
    check(
        "no bias, relu",
        &no_bias,
        input(2, &[8], (8, 16)),
        false,
        None,
        &mut r,
    );
    // A folded BN (scale and shift) with each activation, and a residual (with ReLU, as in a
    // bottleneck, and with none); the sweep covers sigmoid with a residual.
    for (act, residual) in [
        (Activation::Relu, true),
        (Activation::Sigmoid, false),
        (Activation::None, true),
    ] {
        let p = folded(d, act, &mut r);
        let what = format!("folded BN, {act:?}, residual {residual}");
        check(&what, &p, input(2, &[8], (8, 16)), residual, None, &mut r);
    }
}

#[test]
fn concatenated_inputs() {
    let mut r = rng(6);
    // Two and three inputs with uneven channel counts, on both kernels.
    for (split, hw) in [
        (vec![5, 8], (12, 16)),
        (vec![5, 8, 3], (12, 16)),
        (vec![5, 8, 3], (13, 13)),
    ] {
        let cin = split.iter().sum();
        let d = desc(cin, 16, 3, 1);
        let p = folded(d, Activation::Relu, &mut r);
        check(
            &format!("{split:?} {hw:?}"),
            &p,
            input(2, &split, hw),
            false,
            None,
            &mut r,
        );
    }
}

#[test]
fn every_register_block() {
    let mut r = rng(7);
    let d = desc(5, 16, 3, 1);
    let p = folded(d, Activation::Relu, &mut r);
    // Every channel-block width and row count (the lavapipe defaults are 4×2, 2×3 and 1×4; a
    // GPU gets 2×1 in workgroups of 64).
    for (cv, units, wg) in [(2, 1, 64), (2, 3, 16), (3, 4, 16), (4, 1, 8)] {
        let tile = Tile { cv, units, wg };
        check(
            &format!("{tile:?}"),
            &p,
            input(2, &[5], (10, 16)),
            false,
            Some(tile),
            &mut r,
        );
    }
    assert!(Conv2d::with_tile(
        ctx(),
        &p,
        Tile {
            cv: 5,
            units: 1,
            wg: 32
        }
    )
    .is_err());
    assert!(Conv2d::with_tile(
        ctx(),
        &p,
        Tile {
            cv: 4,
            units: 1,
            wg: 12
        }
    )
    .is_err());
}

/// The pointwise kernel against the reference: both channel blocks (32 and 64 channels), output
/// channels that end inside a block or a vec4, input channels that end inside a chunk of 8,
/// stride 2, batch 2 with quads per image odd (the two quads of a group in different images),
/// padding lanes, the residual and every activation; and the direct kernel where it gives way
/// (a concatenation, maps too small to fill a subgroup).
#[test]
fn pointwise_matches_the_reference() {
    if ctx().subgroup_size() != Some(8) {
        let p = folded(desc(8, 32, 1, 1), Activation::None, &mut rng(23));
        let tile = Tile::for_method(ctx().profile, &p.desc, Method::Pointwise);
        let err = Conv2d::with_method(ctx(), &p, tile, Method::Pointwise)
            .err()
            .expect("the pointwise kernel accepted an adapter without subgroups of 8");
        assert!(err.to_string().contains("subgroups"), "{err}");
        return;
    }
    let mut r = rng(23);
    // (stride, cin, cout, batch, H×W, activation, residual)
    type Case = (usize, usize, usize, usize, (usize, usize), Activation, bool);
    let cases: [Case; 6] = [
        // 64-channel blocks; 39 quads per image, 39 groups: 1 padding lane.
        (1, 13, 80, 2, (13, 12), Activation::Relu, true),
        (1, 24, 64, 1, (16, 12), Activation::Relu, false),
        // 32-channel blocks, the second ending inside a vec4.
        (1, 5, 42, 2, (8, 12), Activation::Sigmoid, false),
        (1, 40, 32, 1, (12, 28), Activation::None, true),
        // Stride 2: 16×8 and 33×4 outputs (33 quads per image).
        (2, 19, 72, 2, (32, 16), Activation::Relu, false),
        (2, 8, 48, 2, (66, 8), Activation::Relu, true),
    ];
    for (stride, cin, cout, n, hw, act, residual) in cases {
        let d = Conv2dDesc {
            cin,
            cout,
            kernel: 1,
            stride,
            pad: 0,
        };
        let p = folded(d, act, &mut r);
        let layer = Conv2d::new(ctx(), &p).unwrap();
        let x = Shape::new(n, cin, hw.0, hw.1);
        // The CPU profile's choice; the GPU profile runs these shapes on the direct kernel.
        if cpu_profile() {
            assert_eq!(layer.method(), Method::Pointwise, "{d:?}");
            assert_eq!(layer.launch_method(x), Method::Pointwise, "{d:?} {x}");
        }
        let what = format!("pointwise {d:?} n {n} {hw:?} {act:?} residual {residual}");
        compare(&what, &layer, &p, input(n, &[cin], hw), residual, &mut r);
    }
    // A concatenation, and a 4×4 map (2 groups of 8 pixels), take the direct kernel.
    let p = folded(desc(24, 64, 1, 1), Activation::Relu, &mut r);
    let layer = Conv2d::new(ctx(), &p).unwrap();
    assert_eq!(layer.launch_method(Shape::new(1, 24, 4, 4)), Method::Direct);
    compare(
        "pointwise, concatenation",
        &layer,
        &p,
        input(1, &[16, 8], (8, 8)),
        false,
        &mut r,
    );
    compare(
        "pointwise, 4×4",
        &layer,
        &p,
        input(1, &[24], (4, 4)),
        false,
        &mut r,
    );
    // It reads the direct packing of 16-channel blocks, and needs 32 output channels.
    let tile = Tile {
        cv: 2,
        units: 4,
        wg: 32,
    };
    for (p, tile) in [
        (&p, tile),
        (
            &folded(desc(8, 16, 1, 1), Activation::None, &mut r),
            Tile::for_method(ctx().profile, &desc(8, 16, 1, 1), Method::Pointwise),
        ),
    ] {
        let err = Conv2d::with_method(ctx(), p, tile, Method::Pointwise)
            .err()
            .expect("the pointwise kernel accepted a layer it cannot do");
        assert!(err.to_string().contains("pointwise"), "{err}");
    }
}

#[test]
fn method_choice() {
    use i2uv::gpu::KernelProfile::{Cpu, Gpu};
    let lateral = desc(512, 256, 3, 1);
    // lavapipe (subgroups of 8): Winograd's F(4×4, 3×3) for wide 3×3 stride-1 layers only.
    assert_eq!(Method::preferred(Cpu, Some(8), &lateral), Method::Winograd);
    for d in [
        desc(64, 3, 3, 1),
        desc(64, 64, 3, 2),
        desc(64, 32, 5, 1),
        desc(64, 16, 1, 1),
    ] {
        assert_eq!(Method::preferred(Cpu, Some(8), &d), Method::Direct, "{d:?}");
    }
    // The pointwise kernel for 1×1 layers of at least 32 output channels, either stride.
    for d in [desc(64, 64, 1, 1), desc(256, 512, 1, 2), desc(7, 32, 1, 1)] {
        assert_eq!(
            Method::preferred(Cpu, Some(8), &d),
            Method::Pointwise,
            "{d:?}"
        );
        assert_eq!(Method::preferred(Gpu, Some(8), &d), Method::Direct, "{d:?}");
        assert_eq!(Method::preferred(Cpu, None, &d), Method::Direct, "{d:?}");
    }
    // No subgroups of 8, or a real GPU: direct.
    for (profile, subgroups) in [
        (Cpu, None),
        (Cpu, Some(16)),
        (Gpu, Some(8)),
        (Gpu, Some(32)),
    ] {
        assert_eq!(
            Method::preferred(profile, subgroups, &lateral),
            Method::Direct,
            "{profile:?} {subgroups:?}"
        );
    }
    assert_eq!(
        Tile::for_method(Cpu, &lateral, Method::Winograd),
        WINOGRAD_TILE
    );
    // A Winograd layer takes the direct kernels where the input is not vectorisable, or where its
    // pixel groups (4 rows × 8 columns) are too few to fill subgroups and the output narrower
    // than 8 columns; with 8 or more it runs without shared weights (8×8 at batch 1 or 2).
    let d = desc(32, 32, 3, 1);
    let p = folded(d, Activation::Relu, &mut rng(5));
    let layer = Conv2d::with_method(ctx(), &p, WINOGRAD_TILE, Method::Winograd).unwrap();
    for (input, method) in [
        (Shape::new(1, 32, 4, 4), Method::Direct),
        (Shape::new(8, 32, 4, 4), Method::Winograd),
        (Shape::new(1, 32, 8, 8), Method::Winograd),
        (Shape::new(2, 32, 8, 8), Method::Winograd),
        (Shape::new(4, 32, 8, 8), Method::Winograd),
        (Shape::new(1, 32, 16, 16), Method::Winograd),
        (Shape::new(1, 32, 13, 13), Method::Direct),
        (Shape::new(1, 32, 64, 36), Method::Winograd),
    ] {
        assert_eq!(layer.launch_method(input), method, "{input}");
    }
}

/// The Winograd kernel, F(4×4, 3×3), against the reference, whatever the adapter would choose:
/// heights that end inside a tile, widths that end inside a run of 8 columns (a whole tile
/// outside), padding lanes, channel counts that do not fill the 16-channel block, 300 input
/// channels (the transforms' rounding accumulates), batch 2, a three-way concatenation, the
/// residual and every activation; small maps without shared weights, and the direct fallback on
/// the same weights. (Three pipelines: one input, the concatenation, and small maps.)
#[test]
fn winograd_matches_the_reference() {
    let mut r = rng(24);
    // (cout, input channels per tensor, H×W, activation, residual)
    type Case<'a> = (usize, &'a [usize], (usize, usize), Activation, bool);
    // Every case fills whole subgroups, so that the kernel runs (asserted): at batch 2,
    // 2·⌈H/4⌉·⌈W/8⌉ pixel groups of 4 rows × 8 columns.
    let cases: [Case; 5] = [
        // 32 groups; the last tile row is three rows, the last run of 8 columns one tile.
        (16, &[7], (15, 28), Activation::Relu, false),
        // 36 groups: 4 padding lanes; the second channel block has 4 channels.
        (20, &[9], (22, 20), Activation::Sigmoid, true),
        (8, &[3, 6, 4], (8, 32), Activation::None, true),
        (3, &[5], (16, 16), Activation::Relu, false),
        (16, &[300], (8, 16), Activation::None, false),
    ];
    // Maps whose pixel groups do not fill subgroups, at batch 1: without shared weights (OWN)
    // where the output is at least 8 columns wide (two channel blocks on 8×8; 3 × 3 groups on
    // 12×20, the last column of groups half outside, a block of 4 channels, the residual), else
    // direct (below).
    let own_cases: [Case; 2] = [
        (32, &[24], (8, 8), Activation::Relu, false),
        (20, &[9], (12, 20), Activation::Sigmoid, true),
    ];
    let runs = [
        (2, "shared weights", &cases[..]),
        (1, "own weights", &own_cases[..]),
    ];
    for (n, form, cases) in runs {
        for &(cout, split, hw, act, residual) in cases {
            let d = desc(split.iter().sum(), cout, 3, 1);
            let p = folded(d, act, &mut r);
            let layer = Conv2d::with_method(ctx(), &p, WINOGRAD_TILE, Method::Winograd).unwrap();
            assert_eq!(layer.method(), Method::Winograd);
            let x = Shape::new(n, split[0], hw.0, hw.1);
            assert_eq!(layer.launch_method(x), Method::Winograd, "{d:?} {hw:?}");
            let what = format!(
                "winograd, {form}, {d:?} {act:?} residual {residual} {split:?} n {n} {hw:?}"
            );
            compare(&what, &layer, &p, input(n, split, hw), residual, &mut r);
        }
    }
    let d = desc(32, 32, 3, 1);
    let p = folded(d, Activation::Relu, &mut rng(6));
    let layer = Conv2d::with_method(ctx(), &p, WINOGRAD_TILE, Method::Winograd).unwrap();
    let x = Shape::new(1, 32, 4, 4);
    assert_eq!(layer.launch_method(x), Method::Direct);
    compare(
        "winograd layer on a 4×4 map",
        &layer,
        &p,
        input(1, &[32], (4, 4)),
        false,
        &mut r,
    );
    // Only 3×3, stride 1, padding 1.
    for d in [desc(4, 8, 5, 1), desc(4, 8, 3, 2)] {
        let p = folded(d, Activation::None, &mut r);
        let tile = Tile::for_method(i2uv::gpu::KernelProfile::Cpu, &d, Method::Winograd);
        let err = Conv2d::with_method(ctx(), &p, tile, Method::Winograd)
            .err()
            .expect("winograd accepted a shape it cannot do");
        assert!(err.to_string().contains("Winograd"), "{err}");
    }
}

#[test]
fn shapes_and_macs() {
    let d = Conv2dDesc {
        cin: 64,
        cout: 128,
        kernel: 3,
        stride: 2,
        pad: 1,
    };
    assert_eq!(d.output_hw(64, 63), (32, 32));
    assert_eq!(d.macs(2, 64, 64), 2 * 128 * 32 * 32 * 64 * 9);
    let stem = Conv2dDesc {
        cin: 3,
        cout: 64,
        kernel: 7,
        stride: 2,
        pad: 3,
    };
    assert_eq!(stem.output_hw(256, 256), (128, 128));
    let one = Conv2dDesc {
        cin: 1,
        cout: 1,
        kernel: 1,
        stride: 1,
        pad: 0,
    };
    // A 1×1 identity conv: the reference returns its input.
    let x = random(Shape::new(1, 1, 3, 5), &mut rng(8));
    let y = conv2d_ref(one, &[(&x.to_f64(), x.shape)], &[1.0], None);
    assert_eq!(y, x.to_f64());
}

#[test]
fn bad_shapes_are_errors() {
    let mut r = rng(9);
    let d = desc(8, 16, 3, 1);
    let p = folded(d, Activation::None, &mut r);
    let layer = Conv2d::new(ctx(), &p).unwrap();
    let err = |e: i2uv::Error| e.to_string();

    // Channels that do not add up to cin.
    let e = err(layer
        .output_shape(&[Shape::new(1, 5, 8, 8), Shape::new(1, 4, 8, 8)])
        .unwrap_err());
    assert!(e.contains("9 channels") && e.contains("cin = 8"), "{e}");
    // Concatenated inputs of different sizes.
    let e = err(layer
        .output_shape(&[Shape::new(1, 4, 8, 8), Shape::new(1, 4, 8, 9)])
        .unwrap_err());
    assert!(e.contains("differ"), "{e}");
    // No input, too many inputs, an input smaller than the kernel.
    assert!(layer.output_shape(&[]).is_err());
    assert!(layer.output_shape(&[Shape::new(1, 2, 8, 8); 4]).is_err());
    let tiny = Conv2d::new(ctx(), &folded(desc(8, 16, 5, 1), Activation::None, &mut r)).unwrap();
    let tiny_desc = Conv2dDesc {
        pad: 0,
        ..tiny.desc()
    };
    let tiny = Conv2d::new(ctx(), &folded(tiny_desc, Activation::None, &mut r)).unwrap();
    assert!(tiny.output_shape(&[Shape::new(1, 8, 4, 4)]).is_err());

    // Wrong output or residual shape at record time.
    let x = upload(&random(Shape::new(1, 8, 8, 8), &mut r));
    let out = poisoned(Shape::new(1, 16, 8, 4));
    let mut rec = Recorder::new(ctx());
    let e = err(layer.record(&mut rec, &[&x], None, &out).unwrap_err());
    assert!(
        e.contains("output is [1, 16, 8, 4], expected [1, 16, 8, 8]"),
        "{e}"
    );
    let out = poisoned(Shape::new(1, 16, 8, 8));
    let res = poisoned(Shape::new(1, 8, 8, 8));
    let e = err(layer.record(&mut rec, &[&x], Some(&res), &out).unwrap_err());
    assert!(e.contains("residual"), "{e}");
    // Writing the input in place is refused.
    let same = upload(&random(Shape::new(1, 16, 8, 8), &mut r));
    let square = Conv2d::new(ctx(), &folded(desc(16, 16, 3, 1), Activation::None, &mut r)).unwrap();
    assert!(square.record(&mut rec, &[&same], None, &same).is_err());
    assert_eq!(rec.dispatch_count(), 0);

    // Bad parameters at creation.
    let mut bad = p.clone();
    bad.weight.pop();
    let e = err(Conv2d::new(ctx(), &bad).err().unwrap());
    assert!(e.contains("weight has 1151 values, expected 1152"), "{e}");
    let mut bad = p.clone();
    bad.shift.push(0.0);
    let e = err(Conv2d::new(ctx(), &bad).err().unwrap());
    assert!(e.contains("shift has 17 values"), "{e}");
    for d in [
        Conv2dDesc { stride: 3, ..d },
        Conv2dDesc {
            kernel: 11,
            pad: 5,
            ..d
        },
        Conv2dDesc { pad: 3, ..d },
        Conv2dDesc { cin: 0, ..d },
    ] {
        let n = d.cout * d.cin * d.kernel * d.kernel;
        let p = Conv2dParams::with_bias(d, vec![0.5; n], None, Activation::None);
        assert!(Conv2d::new(ctx(), &p).is_err(), "{d:?} accepted");
    }
}

#[test]
fn tile_choice() {
    use i2uv::gpu::KernelProfile;
    let lateral = desc(512, 256, 3, 1);
    let head = desc(64, 3, 3, 1);
    let sr = desc(64, 32, 5, 1);
    // lavapipe: 16 channels × 2 rows, narrow channel blocks get more rows, 5×5+ get 8 × 3.
    assert_eq!(
        Tile::choose(KernelProfile::Cpu, &lateral),
        Tile {
            cv: 4,
            units: 2,
            wg: 32
        }
    );
    assert_eq!(
        Tile::choose(KernelProfile::Cpu, &head),
        Tile {
            cv: 1,
            units: 4,
            wg: 32
        }
    );
    assert_eq!(
        Tile::choose(KernelProfile::Cpu, &sr),
        Tile {
            cv: 2,
            units: 3,
            wg: 32
        }
    );
    // A GPU: small blocks.
    for d in [lateral, head, sr] {
        let t = Tile::choose(KernelProfile::Gpu, &d);
        assert!(t.cv <= 2 && t.units == 1, "{t:?}");
    }
    // Small outputs get smaller workgroups, never fewer than 8 invocations; large ones keep theirs.
    let t = Tile {
        cv: 4,
        units: 2,
        wg: 32,
    };
    assert_eq!(t.fitted(Shape::new(1, 256, 32, 32), 256), t);
    assert_eq!(t.fitted(Shape::new(1, 512, 8, 8), 512).wg, 16);
    assert_eq!(t.fitted(Shape::new(1, 3, 4, 8), 3).wg, 8);
    assert_eq!(t.invocations(Shape::new(2, 20, 9, 17), 20), 2 * 5 * 3 * 2);
}

/// The direct kernel with each subgroup's weight loads shared (lavapipe's default where the
/// pixel groups fill subgroups) against the reference, and the same layers with sharing off:
/// pixel groups that leave the last subgroup part-empty (padding lanes), kernel rows of up to
/// 36 weight vec4s (9×9 with 16 channels: every lane's five loads), stride 2, batch 2, partial
/// channel blocks and a three-way concatenation.
#[test]
fn shared_weight_loads_match_the_reference() {
    if ctx().subgroup_size() != Some(8) {
        // Only adapters with subgroups of 8 share; the other tests cover the direct kernel there.
        assert!(!i2uv::ops::conv2d::shares_weights_on(
            ctx().profile,
            ctx().subgroup_size()
        ));
        return;
    }
    let mut r = rng(22);
    // (kernel, stride, cout, input channels per tensor, batch, H×W, block (cv, units), residual)
    type Case<'a> = (
        usize,
        usize,
        usize,
        &'a [usize],
        usize,
        (usize, usize),
        (usize, usize),
        bool,
    );
    let cases: [Case; 4] = [
        // 257 groups of one row: 7 padding lanes; 9 taps × 4 vec4s = 36 per kernel row.
        (9, 1, 16, &[3], 1, (257, 8), (4, 1), false),
        // 2 × 22 × 3 = 132 groups (4 padding lanes) in 2 blocks, the second of 5 channels.
        (5, 1, 13, &[6], 2, (64, 24), (2, 3), true),
        // Stride 2: a 72×32 output, 144 groups in 2 blocks.
        (3, 2, 32, &[16], 1, (144, 64), (4, 2), false),
        // Three inputs, 48 groups in 6 blocks.
        (3, 1, 96, &[5, 8, 3], 2, (16, 24), (4, 2), true),
    ];
    for (k, stride, cout, split, n, hw, (cv, units), residual) in cases {
        let d = desc(split.iter().sum(), cout, k, stride);
        let p = folded(d, Activation::Relu, &mut r);
        let tile = Tile { cv, units, wg: 32 };
        for share in [true, false] {
            let layer = Conv2d::with_tile(ctx(), &p, tile)
                .unwrap()
                .with_shared_weights(ctx(), share)
                .unwrap();
            let x = Shape::new(n, split[0], hw.0, hw.1);
            assert_eq!(layer.shares_weights(x), share, "{d:?}");
            let what = format!("{d:?} n {n} {hw:?}, shared {share}");
            compare(&what, &layer, &p, input(n, split, hw), residual, &mut r);
        }
    }
    if !cpu_profile() {
        // What follows is the CPU profile's choice of where to share.
        return;
    }
    // 1×1 layers and tiny dispatches (a decoder head) never share: slower there.
    let p = folded(desc(16, 16, 1, 1), Activation::Relu, &mut r);
    let layer = Conv2d::new(ctx(), &p).unwrap();
    assert!(!layer.shares_weights(Shape::new(1, 16, 64, 64)));
    let p = folded(desc(16, 3, 3, 1), Activation::None, &mut r);
    let layer = Conv2d::new(ctx(), &p).unwrap();
    assert!(!layer.shares_weights(Shape::new(1, 16, 32, 32)));
    // Layers that share with one row per invocation: an 8×8 map at batch 1 has 4 pixel groups
    // of 2 rows, so a direct layer takes rows of one (8 groups) to share (a 3×3 layer there
    // takes the Winograd kernel); strided sharing layers always take one row.
    for (what, d, hw) in [
        ("8×8, 5×5", desc(24, 512, 5, 1), (8, 8)),
        ("stride 2, one row", desc(16, 64, 3, 2), (64, 64)),
    ] {
        let p = folded(d, Activation::Relu, &mut r);
        let layer = Conv2d::new(ctx(), &p).unwrap();
        let x = Shape::new(1, d.cin, hw.0, hw.1);
        assert_eq!(layer.launch_method(x), Method::Direct, "{what}");
        assert!(layer.shares_weights(x), "{what}");
        assert_eq!(layer.launch_tile(x).units, 1, "{what}");
        compare(what, &layer, &p, input(1, &[d.cin], hw), false, &mut r);
    }
}

/// Whether the tests run the CPU-driver kernel profile (the adapter's own, or forced by
/// `I2UV_KERNEL_PROFILE`), whose method and sharing choices some tests assert.
fn cpu_profile() -> bool {
    ctx().profile == i2uv::gpu::KernelProfile::Cpu
}
