mod common;

use common::*;
use i2uv::cpu::HostTensor;
use i2uv::data::{IMAGENET_MEAN, IMAGENET_STD};
use i2uv::train::augment::{
    positions_ref, warp_ref, AugmentConfig, Augmenter, SampleParams, PERMUTATIONS,
};
use i2uv::{Recorder, Shape};

fn to64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

fn to32(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

/// Wide ranges, so that large parts of the image come from outside and every permutation and
/// strong colour changes show.
fn wide() -> AugmentConfig {
    AugmentConfig {
        scale: (0.6, 1.5),
        rotation: std::f32::consts::PI,
        permute_channels: true,
        saturation: (0.0, 1.6),
        grayscale: 0.2,
        brightness: (0.5, 1.8),
    }
}

enum Kind {
    Image,
    Mask,
    Positions,
}

fn run(aug: &Augmenter, kind: Kind, x: &HostTensor) -> Vec<f32> {
    let out = poisoned(x.shape);
    let src = upload(x);
    let mut rec = Recorder::new(ctx());
    match kind {
        Kind::Image => aug.record_image(&mut rec, &src, &out),
        Kind::Mask => aug.record_mask(&mut rec, &src, &out),
        Kind::Positions => aug.record_positions(&mut rec, &src, &out),
    }
    .unwrap();
    rec.run().unwrap();
    out.download(ctx()).unwrap()
}

#[test]
fn image_and_masks_match_reference() {
    let mut r = rng(71);
    for (batch, shape) in [
        (3, Shape::new(2, 3, 29, 29)),
        (2, Shape::new(2, 3, 64, 64)),
        (1, Shape::new(1, 3, 13, 13)),
    ] {
        let size = shape.h;
        let aug = Augmenter::new(ctx(), batch, size, wide()).unwrap();
        let params = aug.draw_params(&mut r);
        aug.set_params(ctx(), &params).unwrap();
        let x = random(shape, &mut r);
        let got = run(&aug, Kind::Image, &x);
        let want = warp_ref(&to64(&x.data), shape, &params, true);
        assert_close(&format!("image {shape}"), &got, &to32(&want), 1e-5);
        for c in [1, 2, 4] {
            let ms = Shape::new(shape.n, c, size, size);
            let m = HostTensor::uniform(ms, 0.0, 1.0, &mut r);
            let got = run(&aug, Kind::Mask, &m);
            let want = warp_ref(&to64(&m.data), ms, &params, false);
            assert_close(&format!("mask {ms}"), &got, &to32(&want), 1e-5);
        }
    }
}

#[test]
fn positions_match_reference() {
    let mut r = rng(72);
    let aug = Augmenter::new(ctx(), 3, 32, wide()).unwrap();
    let params = aug.draw_params(&mut r);
    aug.set_params(ctx(), &params).unwrap();
    for shape in [
        Shape::new(3, 3, 32, 32),
        Shape::new(2, 3, 13, 13),
        Shape::new(3, 3, 4, 4),
        Shape::new(2, 7, 3, 1),
        Shape::new(3, 21, 3, 1),
        Shape::new(1, 778, 3, 1),
    ] {
        let x = HostTensor::uniform(shape, 0.0, 1.0, &mut r);
        let got = run(&aug, Kind::Positions, &x);
        let want = positions_ref(&to64(&x.data), shape, &params).unwrap();
        assert_close(&format!("positions {shape}"), &got, &to32(&want), 1e-6);
    }
}

#[test]
fn identity_is_exact() {
    let mut r = rng(73);
    let aug = Augmenter::new(ctx(), 2, 24, wide()).unwrap();
    // Starts at identity; draw something, then reset.
    aug.draw(ctx(), &mut r).unwrap();
    aug.set_identity(ctx()).unwrap();
    let none = Augmenter::new(ctx(), 2, 24, AugmentConfig::none()).unwrap();
    none.draw(ctx(), &mut r).unwrap();
    for a in [&aug, &none] {
        let x = random(Shape::new(2, 3, 24, 24), &mut r);
        assert_eq!(run(a, Kind::Image, &x), x.data);
        let m = random(Shape::new(2, 1, 24, 24), &mut r);
        assert_eq!(run(a, Kind::Mask, &m), m.data);
        for s in [Shape::new(2, 3, 12, 12), Shape::new(2, 21, 3, 1)] {
            let p = HostTensor::uniform(s, 0.0, 1.0, &mut r);
            assert_eq!(run(a, Kind::Positions, &p), p.data);
        }
    }
}

#[test]
fn draws_are_deterministic_and_in_range() {
    let config = AugmentConfig::default();
    let aug = Augmenter::new(ctx(), 64, 16, config).unwrap();
    let a = aug.draw_params(&mut rng(5));
    let b = aug.draw_params(&mut rng(5));
    assert_eq!(a, b);
    assert_ne!(a, aug.draw_params(&mut rng(6)));
    let mut seen = [false; 6];
    for p in &a {
        assert!((0.9..=1.1).contains(&p.scale), "{p:?}");
        assert!(
            p.rotation.abs() <= std::f64::consts::FRAC_PI_6 + 1e-12,
            "{p:?}"
        );
        seen[PERMUTATIONS
            .iter()
            .position(|q| *q == p.permutation)
            .unwrap()] = true;
        assert!(
            p.saturation == 0.0 || (0.5..=1.3).contains(&p.saturation),
            "{p:?}"
        );
        assert!((0.75..=1.3 + 1e-12).contains(&p.brightness), "{p:?}");
    }
    assert!(
        seen.iter().all(|&s| s),
        "every permutation is drawn: {seen:?}"
    );
    let greys = a.iter().filter(|p| p.saturation == 0.0).count();
    assert!((1..=16).contains(&greys), "{greys} grey of 64");
    // Without a colour change nothing more is drawn: the draws are those of before it existed.
    let plain = AugmentConfig {
        saturation: (1.0, 1.0),
        grayscale: 0.0,
        brightness: (1.0, 1.0),
        ..config
    };
    let aug3 = Augmenter::new(ctx(), 64, 16, plain).unwrap();
    let mut r = rng(5);
    let drawn = aug3.draw_params(&mut r);
    assert!(drawn
        .iter()
        .all(|p| p.saturation == 1.0 && p.brightness == 1.0));
    let mut again = rng(5);
    for _ in 0..64 {
        again.next_f64();
        again.next_f64();
        again.next_u64();
    }
    assert_eq!(r.next_u64(), again.next_u64(), "three draws per sample");
    let fixed = AugmentConfig {
        permute_channels: false,
        ..config
    };
    let aug2 = Augmenter::new(ctx(), 64, 16, fixed).unwrap();
    assert!(aug2
        .draw_params(&mut rng(5))
        .iter()
        .all(|p| p.permutation == [0, 1, 2]));

    // The GPU results of two augmenters drawn from the same seed are bit-identical.
    let x = random(Shape::new(2, 3, 16, 16), &mut rng(7));
    let outs: Vec<Vec<f32>> = (0..2)
        .map(|_| {
            let aug = Augmenter::new(ctx(), 2, 16, wide()).unwrap();
            aug.draw(ctx(), &mut rng(9)).unwrap();
            run(&aug, Kind::Image, &x)
        })
        .collect();
    assert_eq!(outs[0], outs[1]);
}

/// n samples of one RGB colour, ImageNet-normalised.
fn constant_image(n: usize, s: usize, rgb: [f64; 3]) -> HostTensor {
    let mut x = HostTensor::zeros(Shape::new(n, 3, s, s));
    for (i, v) in x.data.iter_mut().enumerate() {
        let c = (i / (s * s)) % 3;
        *v = ((rgb[c] - IMAGENET_MEAN[c] as f64) / IMAGENET_STD[c] as f64) as f32;
    }
    x
}

#[test]
fn channels_are_permuted_in_rgb() {
    // A constant colour image, no geometric change: de-normalised output channel c is the input's
    // RGB channel perm[c].
    let (n, s) = (6, 8);
    let aug = Augmenter::new(ctx(), n, s, AugmentConfig::none()).unwrap();
    let params: Vec<SampleParams> = PERMUTATIONS
        .iter()
        .map(|&permutation| SampleParams {
            permutation,
            ..SampleParams::IDENTITY
        })
        .collect();
    aug.set_params(ctx(), &params).unwrap();
    let rgb = [0.8f64, 0.3, 0.1];
    let got = run(&aug, Kind::Image, &constant_image(n, s, rgb));
    for (k, p) in params.iter().enumerate() {
        for c in 0..3 {
            let v = got[(k * 3 + c) * s * s + 3 * s + 5] as f64;
            let back = v * IMAGENET_STD[c] as f64 + IMAGENET_MEAN[c] as f64;
            assert!(
                (back - rgb[p.permutation[c]]).abs() < 1e-6,
                "sample {k} channel {c}: {back} vs {}",
                rgb[p.permutation[c]]
            );
        }
    }
}

/// A normalised image, black except for red Gaussian dots (σ = 1.5 px) at the given positions.
fn dots_image(n: usize, s: usize, points: &[Vec<[f64; 2]>]) -> HostTensor {
    let shape = Shape::new(n, 3, s, s);
    let mut x = HostTensor::zeros(shape);
    for (k, pts) in points.iter().enumerate() {
        for c in 0..3 {
            for y in 0..s {
                for xx in 0..s {
                    let mut v: f64 = 0.0;
                    if c == 0 {
                        for p in pts {
                            let (dx, dy) =
                                (xx as f64 - p[0] * s as f64, y as f64 - p[1] * s as f64);
                            v += (-(dx * dx + dy * dy) / (2.0 * 1.5 * 1.5)).exp();
                        }
                    }
                    let at = x.index(k, c, y, xx);
                    x.data[at] =
                        ((v.min(1.0) - IMAGENET_MEAN[c] as f64) / IMAGENET_STD[c] as f64) as f32;
                }
            }
        }
    }
    x
}

#[test]
fn warped_image_agrees_with_transformed_vertices() {
    let (n, s, v) = (4, 64, 4);
    let mut r = rng(74);
    let aug = Augmenter::new(
        ctx(),
        n,
        s,
        AugmentConfig {
            scale: (0.8, 1.25),
            rotation: std::f32::consts::FRAC_PI_2,
            // Permutations only: the dot stays in one channel, the others black.
            permute_channels: true,
            ..AugmentConfig::none()
        },
    )
    .unwrap();
    aug.draw(ctx(), &mut r.clone()).unwrap();
    let params = aug.draw_params(&mut r);
    // Well-separated vertices in the centre region (they stay inside the crop whatever the draw).
    let points: Vec<Vec<[f64; 2]>> = (0..n)
        .map(|_| {
            let mut pts: Vec<[f64; 2]> = Vec::new();
            while pts.len() < v {
                let p = [0.3 + 0.4 * r.next_f64(), 0.3 + 0.4 * r.next_f64()];
                if pts.iter().all(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 0.2) {
                    pts.push(p);
                }
            }
            pts
        })
        .collect();
    let image = dots_image(n, s, &points);
    let warped = run(&aug, Kind::Image, &image);
    // Vertices [N, V, 3] (z arbitrary) and the same points as a 1 × V "UV map" [N, 3, 1, V].
    let vs = Shape::new(n, v, 3, 1);
    let mut verts = HostTensor::zeros(vs);
    let ms = Shape::new(n, 3, 1, v);
    let mut map = HostTensor::zeros(ms);
    for (k, pts) in points.iter().enumerate() {
        for (i, p) in pts.iter().enumerate() {
            let z = 0.4 + 0.2 * r.next_f64();
            for (j, val) in [p[0], p[1], z].into_iter().enumerate() {
                verts.data[(k * v + i) * 3 + j] = val as f32;
                map.data[(k * 3 + j) * v + i] = val as f32;
            }
        }
    }
    let moved = run(&aug, Kind::Positions, &verts);
    let moved_map = run(&aug, Kind::Positions, &map);
    for k in 0..n {
        let p = &params[k];
        // The red dot is in the output channel that holds input channel 0.
        let red = p.permutation.iter().position(|&q| q == 0).unwrap();
        let plane = &warped[(k * 3 + red) * s * s..(k * 3 + red + 1) * s * s];
        for i in 0..v {
            let at = (k * v + i) * 3;
            let (x, y, z) = (moved[at], moved[at + 1], moved[at + 2]);
            assert_eq!(
                [x, y, z],
                [
                    moved_map[(k * 3) * v + i],
                    moved_map[(k * 3 + 1) * v + i],
                    moved_map[(k * 3 + 2) * v + i]
                ]
            );
            let z0 = verts.data[at + 2] as f64;
            assert!((z as f64 - (0.5 + p.scale * (z0 - 0.5))).abs() < 1e-6);
            // Intensity-weighted centroid of the dot around the predicted pixel.
            let (cx, cy) = (x as f64 * s as f64, y as f64 * s as f64);
            let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
            for yy in (cy.round() as i64 - 4)..=(cy.round() as i64 + 4) {
                for xx in (cx.round() as i64 - 4)..=(cx.round() as i64 + 4) {
                    let val = plane[yy as usize * s + xx as usize] as f64
                        * IMAGENET_STD[red] as f64
                        + IMAGENET_MEAN[red] as f64;
                    let wgt = (val - 0.02).max(0.0);
                    sw += wgt;
                    sx += wgt * xx as f64;
                    sy += wgt * yy as f64;
                }
            }
            assert!(sw > 1.0, "sample {k} vertex {i}: no dot near ({cx}, {cy})");
            let err = (sx / sw - cx).hypot(sy / sw - cy);
            assert!(
                err < 0.25,
                "sample {k} vertex {i}: dot at ({}, {}), vertex at ({cx}, {cy}); {p:?}",
                sx / sw,
                sy / sw
            );
        }
        // The other channels stay black everywhere.
        for c in (0..3).filter(|&c| c != red) {
            let plane = &warped[(k * 3 + c) * s * s..(k * 3 + c + 1) * s * s];
            let m = plane
                .iter()
                .map(|&v| (v as f64 * IMAGENET_STD[c] as f64 + IMAGENET_MEAN[c] as f64).abs())
                .fold(0.0, f64::max);
            assert!(m < 1e-5, "channel {c} of sample {k} is not black: {m}");
        }
    }
}

#[test]
fn bad_shapes_and_parameters_are_errors() {
    let mut r = rng(75);
    let aug = Augmenter::new(ctx(), 2, 16, wide()).unwrap();
    let mut t = |s: Shape| upload(&random(s, &mut r));
    let mut rec = Recorder::new(ctx());
    let img = t(Shape::new(2, 3, 16, 16));
    let check = |e: i2uv::Error, what: &str| {
        let e = e.to_string();
        assert!(e.contains(what), "{e}");
    };
    for (src, dst) in [
        (Shape::new(2, 4, 16, 16), Shape::new(2, 4, 16, 16)),
        (Shape::new(2, 3, 15, 15), Shape::new(2, 3, 15, 15)),
        (Shape::new(3, 3, 16, 16), Shape::new(3, 3, 16, 16)),
        (Shape::new(2, 3, 16, 16), Shape::new(1, 3, 16, 16)),
    ] {
        let e = aug
            .record_image(&mut rec, &t(src), &poisoned(dst))
            .unwrap_err();
        check(e, "augment image");
    }
    let e = aug
        .record_mask(
            &mut rec,
            &t(Shape::new(2, 5, 16, 16)),
            &poisoned(Shape::new(2, 5, 16, 16)),
        )
        .unwrap_err();
    check(e, "augment mask");
    for s in [
        Shape::new(2, 4, 5, 5),
        Shape::new(2, 21, 2, 1),
        Shape::new(3, 3, 8, 8),
    ] {
        let e = aug
            .record_positions(&mut rec, &t(s), &poisoned(s))
            .unwrap_err();
        check(e, "augment positions");
    }
    // In place is refused by the recorder.
    assert!(aug.record_image(&mut rec, &img, &img).is_err());
    assert_eq!(rec.dispatch_count(), 0);

    for config in [
        AugmentConfig {
            scale: (1.2, 0.8),
            ..wide()
        },
        AugmentConfig {
            scale: (0.0, 1.0),
            ..wide()
        },
        AugmentConfig {
            rotation: -0.1,
            ..wide()
        },
        AugmentConfig {
            rotation: f32::NAN,
            ..wide()
        },
        AugmentConfig {
            saturation: (-0.1, 1.0),
            ..wide()
        },
        AugmentConfig {
            grayscale: 1.5,
            ..wide()
        },
        AugmentConfig {
            brightness: (0.0, 1.0),
            ..wide()
        },
        AugmentConfig {
            brightness: (1.2, f32::INFINITY),
            ..wide()
        },
    ] {
        assert!(Augmenter::new(ctx(), 2, 16, config).is_err(), "{config:?}");
    }
    assert!(Augmenter::new(ctx(), 0, 16, wide()).is_err());
    assert!(aug.set_params(ctx(), &[SampleParams::IDENTITY]).is_err());
    let bad = SampleParams {
        permutation: [0, 0, 1],
        ..SampleParams::IDENTITY
    };
    assert!(aug.set_params(ctx(), &[bad, bad]).is_err());
    let dark = SampleParams {
        brightness: 0.0,
        ..SampleParams::IDENTITY
    };
    assert!(aug.set_params(ctx(), &[dark, dark]).is_err());
}

#[test]
fn colours_change_in_rgb_and_black_stays_black() {
    // Constant colour images, no geometric change: de-normalised output channel c is
    // β·(σ·q_c + (1 − σ)·luma(q)) with q_c = rgb[π(c)]; with a scale below 1 the border comes
    // from outside the crop and must stay black under every colour change.
    let (n, s) = (6, 12);
    let aug = Augmenter::new(ctx(), n, s, wide()).unwrap();
    let mut r = rng(75);
    let params: Vec<SampleParams> = (0..n)
        .map(|k| SampleParams {
            scale: 0.6,
            permutation: PERMUTATIONS[k],
            saturation: [0.0, 0.3, 0.7, 1.0, 1.4, 1.6][k],
            brightness: 0.5 + r.next_f64(),
            ..SampleParams::IDENTITY
        })
        .collect();
    aug.set_params(ctx(), &params).unwrap();
    let rgb = [0.7f64, 0.35, 0.15];
    let got = run(&aug, Kind::Image, &constant_image(n, s, rgb));
    let luma = [0.299, 0.587, 0.114];
    for (k, p) in params.iter().enumerate() {
        let q = p.permutation.map(|j| rgb[j]);
        let y: f64 = (0..3).map(|j| luma[j] * q[j]).sum();
        for c in 0..3 {
            let back = |row: usize, col: usize| {
                got[(k * 3 + c) * s * s + row * s + col] as f64 * IMAGENET_STD[c] as f64
                    + IMAGENET_MEAN[c] as f64
            };
            let want = p.brightness * (p.saturation * q[c] + (1.0 - p.saturation) * y);
            let centre = back(s / 2, s / 2);
            assert!(
                (centre - want).abs() < 1e-5,
                "sample {k} channel {c}: {centre} vs {want}"
            );
            assert!(
                back(0, 0).abs() < 1e-5,
                "sample {k}: the corner is {}",
                back(0, 0)
            );
        }
        if p.saturation == 0.0 {
            let grey: Vec<f64> = (0..3)
                .map(|c| {
                    got[(k * 3 + c) * s * s + (s / 2) * s + s / 2] as f64 * IMAGENET_STD[c] as f64
                        + IMAGENET_MEAN[c] as f64
                })
                .collect();
            assert!((grey[0] - grey[1]).abs() < 1e-5 && (grey[1] - grey[2]).abs() < 1e-5);
        }
    }
}
