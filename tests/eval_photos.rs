//! `eval::photos` and `i2uv eval-photos` on the shipped real photos and their committed MediaPipe
//! landmarks (docs/samples/photos): the file's checks, the training framing, both predictors'
//! scores against a recomputation here, and the command's errors.

mod common;

use std::path::{Path, PathBuf};

use i2uv::eval::photos::{self, LandmarkFile, TrainingFraming, JOINTS, PCK_THRESHOLD};
use i2uv::hand::Side;
use i2uv::model::{ModelConfig, Weights};
use i2uv::synth::assets::Assets;
use i2uv::HandReconstructor;

fn samples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/samples/photos")
}

fn landmarks() -> LandmarkFile {
    LandmarkFile::read(&samples().join("mediapipe_landmarks.json")).unwrap()
}

#[test]
fn committed_landmarks_load_and_score_zero_against_themselves() {
    let file = landmarks();
    assert_eq!(file.images.len(), 5);
    assert_eq!(file.hand_count(), 6);
    let two = &file.images[0];
    assert_eq!(two.image, "google_sample_woman_hands.jpg");
    let sides: Vec<Side> = two.hands.iter().map(|h| h.side).collect();
    assert!(sides.contains(&Side::Left) && sides.contains(&Side::Right));
    for photo in &file.images {
        let img = i2uv::infer::preprocess::load_image(&samples().join(&photo.image)).unwrap();
        assert_eq!((img.width(), img.height()), (photo.width, photo.height));
        for h in &photo.hands {
            let s = photos::score_2d(&h.landmarks, &h.landmarks, h.diagonal()).unwrap();
            assert_eq!((s.mean_error, s.pck), (0.0, 1.0));
            // The landmarks lie in the photo.
            assert!(h.landmarks.iter().all(|p| p[0] > -1.0
                && p[1] > -1.0
                && p[0] < photo.width as f64
                && p[1] < photo.height as f64));
        }
    }
}

#[test]
fn training_framing_is_that_of_the_synthetic_crops() {
    let f = TrainingFraming::measure(&Assets::generic().unwrap(), 0, 128, 100).unwrap();
    // The mesh spans about 3/4 of a training crop; the joints, inside it, less.
    assert!(
        f.joint_ratio > 0.45 && f.joint_ratio < 0.75,
        "{}",
        f.joint_ratio
    );
    for c in f.box_centre {
        assert!((c - 0.5).abs() < 0.06, "{:?}", f.box_centre);
    }
    // Mostly upright views: the mean wrist lies below the mean middle fingertip.
    assert!(f.mean_joints[0][1] > f.mean_joints[12][1] + 0.05, "{f:?}");
}

#[test]
fn photos_are_scored_beside_the_constant_predictor() {
    let mut file = landmarks();
    // One left hand and one right hand, each the only one in its photo.
    file.images
        .retain(|p| p.image == "pointing_up.jpg" || p.image == "thumbs_up.jpg");
    let weights = Weights::init(&ModelConfig::small(), 0).unwrap();
    let framing = TrainingFraming::measure(&Assets::generic().unwrap(), 0, 128, 20).unwrap();
    let mut rec = HandReconstructor::builder(common::ctx(), &weights)
        .keep_maps(false)
        .build()
        .unwrap();
    let mut done = 0;
    let report = photos::evaluate(&mut rec, &file, &samples(), &framing, |n| done += n).unwrap();
    assert_eq!(done, 2);
    assert_eq!(report.hands.len(), 2);

    let s = 128.0;
    let mut total = [0.0; 2];
    for (h, photo) in report.hands.iter().zip(&file.images) {
        let r = &photo.hands[0];
        assert_eq!(h.side, r.side);
        // The crop, recomputed: side = larger box side / ratio, the box centre where training
        // crops have it (x mirrored for a left hand).
        let [bx, by, bw, bh] = r.bbox;
        let size = bw.max(bh) / framing.joint_ratio;
        let cx = match r.side {
            Side::Right => framing.box_centre[0],
            Side::Left => (s - 1.0) / s - framing.box_centre[0],
        };
        let x0 = bx + 0.5 * bw - cx * size;
        let y0 = by + 0.5 * bh - framing.box_centre[1] * size;
        assert!((h.crop.size - size).abs() < 1e-9 && (h.crop.x0 - x0).abs() < 1e-9);
        assert!((h.crop.y0 - y0).abs() < 1e-9);

        // The constant predictor, recomputed on the CPU.
        let diag = bw.hypot(bh);
        let mut err = 0.0;
        let mut within = 0;
        for (j, m) in framing.mean_joints.iter().enumerate() {
            let mx = match r.side {
                Side::Right => m[0],
                Side::Left => (s - 1.0) / s - m[0],
            };
            let p = [x0 + mx * size, y0 + m[1] * size];
            let d = (p[0] - r.landmarks[j][0]).hypot(p[1] - r.landmarks[j][1]) / diag;
            err += d / JOINTS as f64;
            within += (d <= PCK_THRESHOLD) as usize;
        }
        assert!(err.is_finite() && err > 0.0);
        assert!((h.constant.mean_error - err).abs() < 1e-9, "{err} {h:?}");
        assert!((h.constant.pck - within as f64 / JOINTS as f64).abs() < 1e-12);
        total[0] += err / 2.0;
        total[1] += within as f64 / (2 * JOINTS) as f64;

        // Ours: the UV x, y are sigmoids, so every joint lies in the crop ((S − 1)/S − x of a
        // left hand's mirrored crop reaches −1/S).
        assert_eq!(h.joints2d.len(), JOINTS);
        for p in &h.joints2d {
            let u = (p[0] - h.crop.x0) / h.crop.size;
            let v = (p[1] - h.crop.y0) / h.crop.size;
            assert!(u >= -1.0 / s - 1e-6 && u <= 1.0 + 1e-6, "{u} {h:?}");
            assert!((-1e-6..=1.0 + 1e-6).contains(&v), "{v} {h:?}");
        }
        let again = photos::score_2d(&h.joints2d, &r.landmarks, diag).unwrap();
        assert_eq!(again, h.ours);
        assert!(h.ours.mean_error.is_finite() && (0.0..=1.0).contains(&h.ours.pck));
    }
    assert!((report.constant.mean_error - total[0]).abs() < 1e-9);
    assert!((report.constant.pck - total[1]).abs() < 1e-12);
    assert_eq!(report.ours.hands, 2);
    assert!(report.table().contains("all hands"));
}

#[test]
fn eval_photos_command_reports_clear_errors() {
    let dir = common::temp_dir("eval-photos");
    let w = dir.join("w.safetensors");
    Weights::init(&common::tiny_config(), 0)
        .unwrap()
        .save(&w, false)
        .unwrap();
    let ws = w.to_str().unwrap();
    let good = std::fs::read_to_string(samples().join("mediapipe_landmarks.json")).unwrap();
    let run = |name: &str, text: Option<&str>, extra: &[&str]| {
        let path = dir.join(name);
        if let Some(t) = text {
            std::fs::write(&path, t).unwrap();
        }
        let p = path.to_str().unwrap().to_string();
        let mut args = vec!["eval-photos", "--weights", ws, "--landmarks", &p];
        args.extend_from_slice(extra);
        let (ok, _, err) = common::run_i2uv(&args);
        assert!(!ok && !err.contains("panicked"), "{err}");
        err
    };
    let e = run("missing.json", None, &[]);
    assert!(
        e.contains("missing.json") && e.contains("No such file"),
        "{e}"
    );
    let e = run("cut.json", Some(&good[..good.len() / 2]), &[]);
    assert!(
        e.contains("cut.json") && e.contains("not a landmark file"),
        "{e}"
    );
    // The first hand loses its last landmark.
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    v["images"][0]["hands"][0]["landmarks"]
        .as_array_mut()
        .unwrap()
        .pop();
    let e = run("short.json", Some(&v.to_string()), &[]);
    assert!(
        e.contains("short.json")
            && e.contains("google_sample_woman_hands.jpg hand 0")
            && e.contains("20 landmarks, expected 21"),
        "{e}"
    );
    // Photos not beside the file.
    let e = run("elsewhere.json", Some(&good), &[]);
    assert!(
        e.contains("google_sample_woman_hands.jpg") && e.contains("does not exist"),
        "{e}"
    );
    let e = run("x.json", Some(&good), &["--photos", "/nonexistent/photos"]);
    assert!(e.contains("/nonexistent/photos"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_photos_command_writes_a_json_report() {
    let dir = common::temp_dir("eval-photos-ok");
    let w = dir.join("w.safetensors");
    Weights::init(&common::tiny_config(), 0)
        .unwrap()
        .save(&w, false)
        .unwrap();
    // The photo with two hands only.
    let mut v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(samples().join("mediapipe_landmarks.json")).unwrap(),
    )
    .unwrap();
    v["images"].as_array_mut().unwrap().truncate(1);
    let lm = dir.join("two-hands.json");
    std::fs::write(&lm, v.to_string()).unwrap();
    let photos_dir = samples();
    let a: Vec<String> = vec![
        "eval-photos".to_string(),
        "--weights".into(),
        w.to_str().unwrap().into(),
        "--landmarks".into(),
        lm.to_str().unwrap().into(),
        "--photos".into(),
        photos_dir.to_str().unwrap().into(),
        "--framing-samples".into(),
        "10".into(),
        "--json".into(),
        "--sheet".into(),
        dir.join("sheet.png").to_str().unwrap().into(),
    ];
    let (ok, out, err) = common::run_i2uv(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["hands"].as_array().unwrap().len(), 2);
    // The sheet: a 256-pixel tile per hand, MediaPipe's joints white where they fall in the crop
    // (ours, drawn after, may cover a few).
    let sheet = image::open(dir.join("sheet.png")).unwrap().to_rgb8();
    assert_eq!(sheet.dimensions(), (2 * 256 + 3 * 4, 256 + 2 * 4));
    let file = LandmarkFile::read(&lm).unwrap();
    for (t, hand) in v["hands"].as_array().unwrap().iter().enumerate() {
        let c = &hand["crop"];
        let [x0, y0, size] = [&c["x0"], &c["y0"], &c["size"]].map(|x| x.as_f64().unwrap());
        let k = hand["hand"].as_u64().unwrap() as usize;
        let white = file.images[0].hands[k]
            .landmarks
            .iter()
            .filter(|q| {
                let tx = ((q[0] - x0) * 256.0 / size).round() as u32 + 4 + t as u32 * 260;
                let ty = ((q[1] - y0) * 256.0 / size).round() as u32 + 4;
                sheet.get_pixel(tx, ty).0 == [255, 255, 255]
            })
            .count();
        assert!(
            white >= 14,
            "hand {t}: {white} of 21 reference joints drawn"
        );
    }
    assert_eq!(v["photos"], 1);
    assert_eq!(v["framing"]["samples"], 10);
    for key in ["ours", "constant"] {
        let e = v[key]["mean_error"].as_f64().unwrap();
        assert!(e.is_finite() && e > 0.0, "{key}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
