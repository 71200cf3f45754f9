//! The shipped model (`weights/i2uv-small.safetensors`, docs/model.md): it loads, is tied to the
//! generic hand's UV layout, and on renders of a seed it never trained on its joints beat the
//! constant mean pose of its training distribution, both Procrustes-aligned.

mod common;

use std::path::Path;

use i2uv::eval::driver::{evaluate, read_dataset};
use i2uv::eval::metrics::{align_w_scale, to_f64, P3};
use i2uv::hand::{HandModel, Side};
use i2uv::{HandReconstructor, Weights};

const SHIPPED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/weights/i2uv-small.safetensors"
);
/// The seed the shipped model trained on (`synth:1001:50000`, docs/training.md §4a).
const TRAINING_SEED: u64 = 1001;
/// A seed no run trained or validated on.
const HELD_OUT_SEED: u64 = 31337;

fn distance(a: &P3, b: &P3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn the_shipped_model_beats_the_mean_pose_on_held_out_renders() {
    let weights = Weights::load(Path::new(SHIPPED)).expect("the shipped weights load");
    let model = HandModel::generic().unwrap();
    let layout = model.template.layout_hash();
    assert!(
        weights.config.template.contains(&layout),
        "trained for template '{}', the generic hand is {layout}",
        weights.config.template
    );
    assert_eq!(weights.config.backbone_width, 32);
    let size = weights.config.input_size;

    // The constant predictor: the mean wrist-relative joints of the training distribution, left
    // hands mirrored into right ones as the loader mirrors them.
    let train_dir = common::fresh_path("shipped-train");
    common::write_synth(&train_dir, TRAINING_SEED, size, 64);
    let train = read_dataset(&train_dir).unwrap();
    let mut mean = vec![[0.0f64; 3]; 21];
    for s in &train {
        let j = to_f64(&s.joints3d);
        let sign = if s.side == Side::Left { -1.0 } else { 1.0 };
        for (m, p) in mean.iter_mut().zip(&j) {
            m[0] += sign * (p[0] - j[0][0]) / train.len() as f64;
            m[1] += (p[1] - j[0][1]) / train.len() as f64;
            m[2] += (p[2] - j[0][2]) / train.len() as f64;
        }
    }

    let val_dir = common::fresh_path("shipped-val");
    common::write_synth(&val_dir, HELD_OUT_SEED, size, 32);
    let val = read_dataset(&val_dir).unwrap();
    let mut constant_mm = 0.0;
    for s in &val {
        let gt = to_f64(&s.joints3d);
        let sign = if s.side == Side::Left { -1.0 } else { 1.0 };
        let guess: Vec<P3> = mean.iter().map(|m| [sign * m[0], m[1], m[2]]).collect();
        let (aligned, _) = align_w_scale(&gt, &guess);
        let err: f64 = gt.iter().zip(&aligned).map(|(g, a)| distance(g, a)).sum();
        constant_mm += 1000.0 * err / (21 * val.len()) as f64;
    }

    let mut rec = HandReconstructor::builder(common::ctx(), &weights)
        .model(model)
        .build()
        .unwrap();
    let (report, _) = evaluate(&mut rec, &val, 8, |_| {}).unwrap();
    let ours_mm = report.joints_pa.mean_mm;
    eprintln!(
        "{} held-out renders: PA-MPJPE {ours_mm:.2} mm, mean pose {constant_mm:.2} mm",
        val.len()
    );
    assert!(
        ours_mm < constant_mm,
        "the shipped model ({ours_mm:.2} mm) does not beat the mean pose ({constant_mm:.2} mm)"
    );
}

#[test]
fn the_overlay_draws_the_fine_mesh_over_the_hand() {
    use i2uv::infer::{export, preprocess, Frame};
    let weights = Weights::load(Path::new(SHIPPED)).unwrap();
    let dir = common::fresh_path("shipped-overlay");
    common::write_synth(&dir, HELD_OUT_SEED + 1, weights.config.input_size, 8);
    let data = i2uv::data::Dataset::open(&dir).unwrap();
    let mut rec = HandReconstructor::builder(common::ctx(), &weights)
        .build()
        .unwrap();
    let fine_edges = i2uv::synth::preview::edges(&rec.fine().mesh.faces);
    let (mut sides, mut lowest) = (Vec::new(), 1.0f64);
    for i in 0..data.len() {
        let s = data.sample(i).unwrap();
        let photo = image::DynamicImage::ImageRgb8(s.image.clone()).to_rgba8();
        let frame = Frame {
            image: &photo,
            crop: preprocess::crop_for(photo.width(), photo.height(), None).unwrap(),
            side: s.side,
            camera: None,
        };
        let hand = rec.reconstruct(&[frame]).unwrap().remove(0);
        assert_eq!(hand.uv_fine.len(), rec.fine().vertex_count());
        let drawn = export::overlay(&photo, &hand, &fine_edges);
        let plain = export::overlay(&photo, &hand, &[]);
        // The pixels the wireframe alone changed: most lie on the rendered hand (its mask, the
        // parts an occluder hides included), for either side.
        let mask = s.mask.expect("synth writes masks");
        let (mut on, mut all) = (0usize, 0usize);
        for (x, y, p) in drawn.enumerate_pixels() {
            if *p != *plain.get_pixel(x, y) {
                all += 1;
                on += usize::from(mask.get_pixel(x, y).0[0] != 0);
            }
        }
        assert!(all > 200, "sample {i}: the wireframe covers {all} pixels");
        let share = on as f64 / all as f64;
        assert!(
            share > 0.7,
            "sample {i} ({:?}): {share:.2} of the wireframe on the hand",
            s.side
        );
        sides.push(s.side);
        lowest = lowest.min(share);
    }
    eprintln!(
        "{} renders: at least {lowest:.2} of the wireframe on the hand",
        sides.len()
    );
    assert!(sides.contains(&Side::Left) && sides.contains(&Side::Right));
}
