//! The video tracker: crops that follow a moving hand, smoothing that removes jitter without
//! lagging far behind, and the plumbing through the real reconstructor.
//!
//! The sequence is a posed template hand moved through a pinhole camera. Its per-frame "network
//! output" is the ground truth seen through the crop the tracker chose, plus noise: no trained
//! weights exist to read rasterised frames, and what is tested here is the tracker, not the
//! network.

mod common;

use i2uv::cpu::Rng;
use i2uv::hand::{HandPose, HandShape, Placement};
use i2uv::infer::preprocess::CROP_RATIO;
use i2uv::{CropBox, Frame, Hand, HandModel, HandReconstructor, HandTracker, Side, Weights};
use i2uv::{Intrinsics, TrackerOptions};
use image::{Rgba, RgbaImage};

const W: u32 = 320;
const H: u32 = 240;
const FPS: f64 = 30.0;
const K: Intrinsics = Intrinsics {
    fx: 300.0,
    fy: 300.0,
    cx: 160.0,
    cy: 120.0,
};

/// Camera-space vertices and keypoints of the hand at frame `i`: still, then moving right at
/// 0.25 m/s (about 150 px/s) for a second, then still.
fn hand_at(model: &HandModel, i: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let posed = model
        .pose(
            &HandPose::named("relaxed").unwrap(),
            &HandShape::default(),
            Side::Right,
        )
        .unwrap();
    let mut place = Placement::facing_camera(posed.keypoints[0], 0.5, 0.3, 0.1);
    let moving = (i.saturating_sub(30)).min(30) as f64 / FPS;
    place.translation.x += -0.12 + 0.25 * moving;
    (place.apply(&posed.vertices), place.apply(&posed.keypoints))
}

fn project(p: &[f32; 3]) -> [f64; 2] {
    let z = p[2] as f64;
    [K.fx * p[0] as f64 / z + K.cx, K.fy * p[1] as f64 / z + K.cy]
}

/// What a perfect network with noisy outputs returns for this crop.
fn observe(
    vertices: &[[f32; 3]],
    keypoints: &[[f32; 3]],
    crop: CropBox,
    rng: &mut Rng,
) -> (Hand, Vec<[f32; 2]>) {
    let mut noise = |s: f32| rng.normal() * s;
    let uv_coarse: Vec<[f32; 3]> = vertices
        .iter()
        .map(|p| {
            let q = project(p);
            [
                ((q[0] - crop.x0) / crop.size) as f32 + noise(0.004),
                ((q[1] - crop.y0) / crop.size) as f32 + noise(0.004),
                0.5,
            ]
        })
        .collect();
    let truth: Vec<[f32; 2]> = keypoints
        .iter()
        .map(|p| project(p).map(|v| v as f32))
        .collect();
    let joints2d = truth
        .iter()
        .map(|j| [j[0] + noise(1.5), j[1] + noise(1.5)])
        .collect();
    let jitter3 = |pts: &[[f32; 3]], noise: &mut dyn FnMut(f32) -> f32| -> Vec<[f32; 3]> {
        pts.iter()
            .map(|p| {
                [
                    p[0] + noise(0.002),
                    p[1] + noise(0.002),
                    p[2] + noise(0.002),
                ]
            })
            .collect()
    };
    let hand = Hand {
        side: Side::Right,
        crop,
        vertices: jitter3(vertices, &mut noise),
        vertices_fine: jitter3(vertices, &mut noise),
        joints3d: jitter3(keypoints, &mut noise),
        joints2d,
        metric: true,
        root_depth: Some(keypoints[0][2] as f64),
        uv_fine: uv_coarse.clone(),
        uv_coarse,
        maps: None,
    };
    (hand, truth)
}

fn rms_step(track: &[Vec<[f32; 2]>]) -> f64 {
    let mut sum = 0.0;
    let mut n = 0;
    for pair in track.windows(2) {
        for (a, b) in pair[0].iter().zip(&pair[1]) {
            sum += ((a[0] - b[0]) as f64).powi(2) + ((a[1] - b[1]) as f64).powi(2);
            n += 1;
        }
    }
    (sum / n as f64).sqrt()
}

fn mean_error(a: &[[f32; 2]], b: &[[f32; 2]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| ((p[0] - q[0]) as f64).hypot((p[1] - q[1]) as f64))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn the_crop_follows_a_moving_hand_and_the_joints_are_smoothed() {
    let model = HandModel::generic().unwrap();
    let mut rng = Rng::new(5);
    let mut tracker = HandTracker::new(Side::Right, TrackerOptions::default());
    let (mut raw, mut smooth) = (Vec::new(), Vec::new());
    let mut moving_error = Vec::new();
    let mut last_error = 0.0;
    for i in 0..90 {
        let (vertices, keypoints) = hand_at(&model, i);
        let crop = tracker.crop(W, H).unwrap();
        // The whole hand is inside the crop, at about the scale the network was trained on.
        let pixels: Vec<[f64; 2]> = vertices.iter().map(project).collect();
        let tight = CropBox::around(&pixels, 1.0).unwrap();
        assert!(
            tight.x0 >= crop.x0
                && tight.y0 >= crop.y0
                && tight.x0 + tight.size <= crop.x0 + crop.size
                && tight.y0 + tight.size <= crop.y0 + crop.size,
            "frame {i}: hand {tight:?} leaves crop {crop:?}"
        );
        if i > 0 {
            let fill = tight.size / crop.size;
            assert!(
                (CROP_RATIO - 0.12..=CROP_RATIO + 0.12).contains(&fill),
                "frame {i}: the hand fills {fill:.2} of the crop"
            );
        }
        let (hand, truth) = observe(&vertices, &keypoints, crop, &mut rng);
        raw.push(hand.joints2d.clone());
        let out = tracker.update(hand, i as f64 / FPS);
        let err = mean_error(&out.joints2d, &truth);
        if (30..60).contains(&i) {
            moving_error.push(err);
        }
        last_error = err;
        smooth.push(out.joints2d);
    }
    // Still phases: the smoothed joints jitter far less than the raw ones.
    for range in [10..30, 70..90] {
        let (r, s) = (
            rms_step(&raw[range.clone()]),
            rms_step(&smooth[range.clone()]),
        );
        eprintln!("frames {range:?}: jitter {s:.2} px, raw {r:.2} px");
        assert!(
            s < 0.5 * r,
            "frames {range:?}: jitter {s:.2} px vs raw {r:.2} px"
        );
    }
    // Moving at 5 px a frame, the smoothed joints lag by less than two frames of motion.
    let lag = moving_error.iter().sum::<f64>() / moving_error.len() as f64;
    eprintln!("mean error while moving {lag:.2} px, after stopping {last_error:.2} px");
    assert!(lag < 10.0, "mean error while moving {lag:.2} px");
    assert!(
        last_error < 2.0,
        "error after the hand stopped {last_error:.2} px"
    );
}

#[test]
fn reset_and_start_set_the_next_crop() {
    let mut tracker = HandTracker::new(Side::Left, TrackerOptions::default());
    let whole = tracker.crop(W, H).unwrap();
    assert_eq!((whole.x0, whole.y0, whole.size), (0.0, -40.0, 320.0));
    let start = CropBox {
        x0: 10.0,
        y0: 20.0,
        size: 100.0,
    };
    tracker.start(start);
    assert_eq!(tracker.crop(W, H).unwrap(), start);
    tracker.reset();
    assert_eq!(tracker.crop(W, H).unwrap(), whole);
}

/// Through the real reconstructor: the next crop is the one placed around the hand it returned.
#[test]
fn track_places_the_next_crop_around_the_reconstructed_hand() {
    let weights = Weights::init(&common::tiny_config(), 3).unwrap();
    let mut rec = HandReconstructor::builder(common::ctx(), &weights)
        .build()
        .unwrap();
    let image = RgbaImage::from_fn(W, H, |x, y| {
        Rgba([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8, 255])
    });
    let mut tracker = HandTracker::new(Side::Right, TrackerOptions::default());
    let crop = tracker.crop(W, H).unwrap();
    let hand = tracker.track(&mut rec, &image, 0.0, None).unwrap();
    assert_eq!(hand.crop, crop);
    // The first frame passes through the filters unchanged.
    let direct = rec
        .reconstruct(&[Frame {
            image: &image,
            crop,
            side: Side::Right,
            camera: None,
        }])
        .unwrap()
        .remove(0);
    assert_eq!(hand.joints2d, direct.joints2d);
    let pixels: Vec<[f64; 2]> = direct
        .uv_coarse
        .iter()
        .map(|p| {
            [
                crop.x0 + p[0] as f64 * crop.size,
                crop.y0 + p[1] as f64 * crop.size,
            ]
        })
        .collect();
    let expected = CropBox::around(&pixels, 1.0 / CROP_RATIO).unwrap();
    match tracker.next_crop() {
        Some(next) => {
            assert!((next.x0 - expected.x0).abs() < 1e-3 * crop.size);
            assert!((next.y0 - expected.y0).abs() < 1e-3 * crop.size);
            assert!((next.size - expected.size).abs() < 1e-3 * crop.size);
        }
        None => assert!(expected.size < TrackerOptions::default().min_crop),
    }
    let second = tracker.track(&mut rec, &image, 1.0 / FPS, None).unwrap();
    assert!(second.joints2d.iter().flatten().all(|v| v.is_finite()));
}
