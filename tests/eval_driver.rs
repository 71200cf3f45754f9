//! `i2uv eval` / `eval-sr` end to end: on datasets `i2uv synth` writes (both formats) with untrained
//! weights, the report is complete, finite and plausible and `--dump-pred` writes FreiHAND's
//! `[xyz, verts]` (the command on one format, the library on the other); on a hand-written FreiHAND_pub_v2 layout, `--data` resolves from the root, a set
//! folder or its `rgb` folder, and missing files are named.

mod common;

use std::path::Path;

use i2uv::data::Dataset;
use i2uv::eval::driver::{
    evaluate, evaluate_sr, locate, read_dataset, read_depth, DatasetLocation, FreihandSet, GtSample,
};
use i2uv::eval::metrics::{to_f64, Evaluator};
use i2uv::eval::sr::{depth_map, score};
use i2uv::eval::Report;
use i2uv::hand::{HandModel, HandPose, HandShape, Intrinsics, Side};
use i2uv::infer::HandReconstructor;
use i2uv::model::Weights;
use image::{Rgb, RgbImage};

type Points = Vec<[f32; 3]>;
/// (vertices, joints) of one sample.
type Gt = (Points, Points);

const K: [[f32; 3]; 3] = [[120.0, 0.0, 31.5], [0.0, 120.0, 31.5], [0.0, 0.0, 1.0]];

/// Two posed hands 0.5 m in front of the camera.
fn hands() -> Vec<Gt> {
    let model = HandModel::generic().unwrap();
    ["open", "fist"]
        .iter()
        .map(|p| {
            let posed = model
                .pose(
                    &HandPose::named(p).unwrap(),
                    &HandShape::default(),
                    Side::Right,
                )
                .unwrap();
            let n = posed.vertices.len() as f32;
            let c = posed
                .vertices
                .iter()
                .fold([0.0f32; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
            let verts: Vec<[f32; 3]> = posed
                .vertices
                .iter()
                .map(|v| [v[0] - c[0] / n, v[1] - c[1] / n, v[2] - c[2] / n + 0.5])
                .collect();
            let joints = model.regress(&verts).unwrap();
            (verts, joints)
        })
        .collect()
}

fn write_json(path: &Path, v: &impl serde::Serialize) {
    std::fs::write(path, serde_json::to_string(v).unwrap()).unwrap();
}

/// FreiHAND_pub_v2's layout (plus FreiHAND_pub_v2_eval's GT): `{set}_*.json` at the root beside
/// `{set}/rgb/`, `images_per_label` images a label (FreiHAND's training set has 4).
fn write_freihand_set(root: &Path, set: &str, data: &[Gt], images_per_label: usize) {
    let rgb = root.join(set).join("rgb");
    std::fs::create_dir_all(&rgb).unwrap();
    let f = |name: &str| root.join(format!("{set}_{name}.json"));
    write_json(&f("K"), &vec![K; data.len()]);
    write_json(&f("xyz"), &data.iter().map(|d| &d.1).collect::<Vec<_>>());
    write_json(&f("verts"), &data.iter().map(|d| &d.0).collect::<Vec<_>>());
    write_json(&f("scale"), &vec![0.03f32; data.len()]);
    for i in 0..data.len() * images_per_label {
        RgbImage::from_fn(64, 64, |x, y| Rgb([(x * 4) as u8, (y * 4) as u8, i as u8]))
            .save(rgb.join(format!("{i:08}.jpg")))
            .unwrap();
    }
}

fn freihand(root: &Path, set: &str) -> DatasetLocation {
    DatasetLocation::Freihand {
        set: FreihandSet::new(root, set),
        sides_from: None,
    }
}

fn err(dir: &Path) -> String {
    locate(dir).unwrap_err().to_string()
}

#[test]
fn freihand_layout_resolves_from_root_set_or_rgb_folder() {
    let data = hands();
    let root = common::temp_dir("eval-layout");
    write_freihand_set(&root, "evaluation", &data, 1);
    write_freihand_set(&root, "training", &data, 4);

    // the root gives the evaluation set; a set folder or its rgb folder that set
    let ev = root.join("evaluation");
    let tr = root.join("training");
    for (dir, set) in [
        (root.clone(), "evaluation"),
        (ev.clone(), "evaluation"),
        (ev.join("rgb"), "evaluation"),
        (tr.clone(), "training"),
        (tr.join("rgb"), "training"),
    ] {
        assert_eq!(
            locate(&dir).unwrap(),
            freihand(&root, set),
            "{}",
            dir.display()
        );
    }

    // the readers give the GT back (training: 4 images a label, image i label i mod 2), and GT as
    // prediction scores perfectly
    for (dir, n) in [(&ev, 2), (&tr, 8)] {
        let gt = read_dataset(dir).unwrap();
        assert_eq!(gt.len(), n);
        let mut ev = Evaluator::new();
        for (i, s) in gt.iter().enumerate() {
            let d = &data[i % 2];
            assert_eq!((&s.vertices, &s.joints3d), (&d.0, &d.1));
            assert_eq!(s.image, dir.join(format!("rgb/{i:08}.jpg")));
            assert!(s.image.is_file() && s.side == Side::Right && s.depth.is_none());
            assert!((s.k[0][0] - 120.0).abs() < 1e-9 && (s.k[1][2] - 31.5).abs() < 1e-9);
            let (x, v) = (to_f64(&s.joints3d), to_f64(&s.vertices));
            ev.feed(&x, &v, &x, &v).unwrap();
        }
        let r = ev.report().unwrap();
        assert!(
            r.joints_pa.mean_mm < 1e-3 && r.f5 == 1.0 && r.f15_pa == 1.0,
            "{r:?}"
        );
    }
    // FreiHAND's training set through the training reader agrees
    let ds = Dataset::open_freihand(&root, "training").unwrap();
    assert_eq!(ds.len(), 8);
    assert_eq!(ds.sample(5).unwrap().joints3d, data[1].1);

    // FreiHAND_pub_v2 without the eval GT: the root falls back to the complete training set, the
    // evaluation folder names what it lacks
    std::fs::remove_file(root.join("evaluation_verts.json")).unwrap();
    std::fs::remove_file(root.join("evaluation_xyz.json")).unwrap();
    assert_eq!(locate(&root).unwrap(), freihand(&root, "training"));
    let e = err(&ev);
    assert!(
        e.contains("evaluation_xyz.json")
            && e.contains("evaluation_verts.json")
            && e.contains("FreiHAND_pub_v2_eval")
            && !e.contains("evaluation_K.json"),
        "{e}"
    );
    // no complete set: both sets' missing files are named
    std::fs::remove_file(root.join("training_K.json")).unwrap();
    let e = err(&root);
    assert!(
        e.contains("training_K.json") && e.contains("evaluation_xyz.json"),
        "{e}"
    );
    std::fs::remove_dir_all(tr.join("rgb")).unwrap();
    write_json(&root.join("training_K.json"), &vec![K; 2]);
    assert!(err(&root).contains("training/rgb"), "{}", err(&root));

    // neither layout: the error says what was looked for; a missing folder says so
    let empty = root.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = err(&empty);
    assert!(
        e.contains("not a dataset") && e.contains("meta.json") && e.contains("_{K,xyz,verts}.json"),
        "{e}"
    );
    assert!(err(&root.join("nowhere")).contains("no such folder"));
    common::remove_temp_dir(&root);
}

fn assert_plausible(r: &Report, n: usize) {
    assert_eq!(r.samples, n);
    let figures = [
        ("joints", &r.joints),
        ("joints_sc_tr", &r.joints_sc_tr),
        ("joints_pa", &r.joints_pa),
        ("mesh", r.mesh.as_ref().expect("MPVPE: same topology")),
        ("mesh_pa", r.mesh_pa.as_ref().expect("PA-MPVPE")),
    ];
    for (name, f) in figures {
        // untrained weights, GT root depth: centimetres off, not metres
        assert!(
            f.mean_mm.is_finite() && f.mean_mm > 0.1 && f.mean_mm < 500.0,
            "{name}: {r:?}"
        );
        assert!((0.0..1.0).contains(&f.auc), "{name}: {r:?}");
    }
    // Procrustes with scale fits at least as well as scale and translation alone
    assert!(
        r.joints_pa.mean_mm <= r.joints_sc_tr.mean_mm * 1.05,
        "{r:?}"
    );
    for (f5, f15) in [(r.f5, r.f15), (r.f5_pa, r.f15_pa)] {
        assert!((0.0..=1.0).contains(&f5) && (0.0..=1.0).contains(&f15) && f5 <= f15);
    }
    assert!(r.f15_pa > r.f5_pa, "{r:?}");
}

/// FreiHAND's prediction format, checked against the GT: n × 21 × 3 and n × V × 3, in metres in
/// the camera (the wrist depth is the GT's, as the protocol gives the root).
fn assert_pred(json: &str, gt: &[GtSample]) {
    let (xyz, verts): (Vec<Points>, Vec<Points>) = serde_json::from_str(json).unwrap();
    assert_eq!((xyz.len(), verts.len()), (gt.len(), gt.len()));
    for ((x, v), s) in xyz.iter().zip(&verts).zip(gt) {
        assert_eq!((x.len(), v.len()), (21, s.vertices.len()));
        assert!(x.iter().chain(v).flatten().all(|c| c.is_finite()));
        assert!((x[0][2] - s.joints3d[0][2]).abs() < 0.01, "{:?}", x[0]);
    }
}

#[test]
fn eval_commands_on_synth_datasets() {
    let root = common::temp_dir("eval-synth");
    let (a, f) = (root.join("i2uv"), root.join("freihand"));
    for (dir, format) in [(&a, "i2uv"), (&f, "freihand")] {
        let (ok, _, e) = common::run_i2uv(&[
            "synth",
            "--count",
            "4",
            "--size",
            "64",
            "--batch",
            "4",
            "--side",
            "both",
            "--format",
            format,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(ok, "{e}");
    }
    // the eval reader and the training reader agree on both formats' labels
    let ga = read_dataset(&a).unwrap();
    let gf = read_dataset(&f).unwrap();
    assert_eq!((ga.len(), gf.len()), (4, 4));
    for (dir, gt) in [(&a, &ga), (&f, &gf)] {
        let ds = Dataset::open(dir).unwrap();
        for (i, s) in gt.iter().enumerate() {
            let d = ds.sample(i).unwrap();
            assert_eq!(
                (&s.joints3d, &s.vertices, s.side),
                (&d.joints3d, &d.vertices, d.side)
            );
            assert!((s.k[0][0] - d.k.fx).abs() < 1e-4 && (s.k[1][2] - d.k.cy).abs() < 1e-4);
            assert!(s.image.is_file());
        }
    }
    assert!(ga.iter().all(|s| s.depth.is_some()) && gf.iter().all(|s| s.depth.is_none()));
    // eval-sr's renderer on the GT mesh reproduces the synth depth maps it scores against
    let faces = HandModel::generic().unwrap().template.faces;
    for s in &ga {
        let (w, h, observed) = read_depth(s.depth.as_ref().unwrap()).unwrap();
        let k = Intrinsics {
            fx: s.k[0][0],
            fy: s.k[1][1],
            cx: s.k[0][2],
            cy: s.k[1][2],
        };
        let z = depth_map(&s.vertices, &faces, &k, w, h);
        let sc = score(&observed, [&z, &z, &z]);
        let covered = |d: &[f32]| d.iter().filter(|&&x| x > 0.0).count();
        assert!(sc.pixels as f64 > 0.9 * covered(&observed).max(covered(&z)) as f64);
        assert!(sc.coarse.rmse_mm < 1.0, "{sc:?}"); // measured 0.2 – 0.4 mm
    }
    assert!(ga.iter().any(|s| s.side == Side::Left) && ga.iter().any(|s| s.side == Side::Right));
    assert_eq!(
        ga.iter().map(|s| s.side).collect::<Vec<_>>(),
        gf.iter().map(|s| s.side).collect::<Vec<_>>()
    );

    let w = root.join("w.safetensors");
    let weights = Weights::init(&common::tiny_config(), 0).unwrap();
    weights.save(&w, false).unwrap();
    let ws = w.to_str().unwrap();
    // The command on the FreiHAND one (named by its rgb folder) in a child process, while this
    // one scores the i2uv one through the library (each compiles the shaders once).
    let pf = root.join("pred-freihand.json");
    let pff = root.join("pred-freihand-fine.json");
    let child = common::i2uv_command(&[
        "eval",
        "--weights",
        ws,
        "--data",
        f.join("training/rgb").to_str().unwrap(),
        "--json",
        "--dump-pred",
        pf.to_str().unwrap(),
        "--dump-pred-fine",
        pff.to_str().unwrap(),
    ])
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    let mut rec = HandReconstructor::builder(common::ctx(), &weights)
        .build()
        .unwrap();
    let mut seen = 0;
    let (ra, pa) = evaluate(&mut rec, &ga, 3, |n| seen += n).unwrap();
    assert_eq!(seen, 4);
    let sr = evaluate_sr(&mut rec, &ga, 3, |_| {}).unwrap();
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("FreiHAND-layout set 'training'"),
        "{stderr}"
    );
    let rf: Report = serde_json::from_slice(&o.stdout).unwrap();
    // The fine mesh beside the coarse one: SRNet's vertex count, finite; `--dump-pred-fine`
    // holds the same joints as `--dump-pred` with the fine mesh.
    let fine_count = i2uv::hand::fine::FineHand::new(&HandModel::generic().unwrap())
        .unwrap()
        .vertex_count();
    assert_eq!(pa.vertices_fine.len(), 4);
    assert!(pa
        .vertices_fine
        .iter()
        .all(|v| v.len() == fine_count && v.iter().flatten().all(|c| c.is_finite())));
    let pa = serde_json::to_string(&pa.freihand).unwrap();
    let pf = std::fs::read_to_string(&pf).unwrap();
    let (xyz, _): (Vec<Points>, Vec<Points>) = serde_json::from_str(&pf).unwrap();
    let (xyz_fine, verts_fine): (Vec<Points>, Vec<Points>) =
        serde_json::from_str(&std::fs::read_to_string(&pff).unwrap()).unwrap();
    assert_eq!(xyz_fine, xyz);
    assert!(verts_fine.iter().all(|v| v.len() == fine_count));
    for (r, pred, gt) in [(&ra, &pa, &ga), (&rf, &pf, &gf)] {
        assert_plausible(r, 4);
        assert_pred(pred, gt);
    }
    // the same scenes, labels and weights: about the same numbers in both formats (JPEG aside)
    assert!((ra.joints_pa.mean_mm - rf.joints_pa.mean_mm).abs() < 5.0);
    // eval-sr: untrained weights give collapsed meshes that cover no pixel, so only the count is
    // checked here; the renderer and the scores are checked on the GT above
    assert!(
        sr.pixels > 0 || (sr.pixels == 0 && sr.coarse.rmse_mm.is_nan()),
        "{sr:?}"
    );

    // clear errors, before any GPU work: eval-sr without depth maps, a folder that is no dataset
    let (ok, _, e) = common::run_i2uv(&["eval-sr", "--weights", ws, "--data", f.to_str().unwrap()]);
    assert!(!ok && e.contains("depth"), "{e}");
    let (ok, _, e) = common::run_i2uv(&["eval", "--weights", ws, "--data", root.to_str().unwrap()]);
    assert!(!ok && e.contains("not a dataset"), "{e}");
    common::remove_temp_dir(&root);
}
