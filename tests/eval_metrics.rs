//! The metrics against an independent numpy/scipy computation (python/eval_check.py): the
//! committed fixture always, and a fresh run of the script when python3 has numpy and scipy.

use std::path::{Path, PathBuf};
use std::process::Command;

use i2uv::eval::metrics::{self, Evaluator, Report, P3};

fn points(v: &serde_json::Value) -> Vec<P3> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let p = p.as_array().unwrap();
            [
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap(),
                p[2].as_f64().unwrap(),
            ]
        })
        .collect()
}

fn close(what: &str, a: f64, b: f64) {
    assert!(
        (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
        "{what}: ours {a} vs numpy/scipy {b}"
    );
}

fn check_file(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cases = json["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let mut ev = Evaluator::new();
        for s in case["samples"].as_array().unwrap() {
            ev.feed(
                &points(&s["gt_xyz"]),
                &points(&s["gt_verts"]),
                &points(&s["pred_xyz"]),
                &points(&s["pred_verts"]),
            )
            .unwrap();
        }
        let ours = ev.report().unwrap();
        let want: Report = serde_json::from_value(case["expected"].clone()).unwrap();
        assert_eq!(ours.samples, want.samples);
        let figs = |r: &Report| {
            vec![
                ("joints", Some(r.joints.clone())),
                ("joints_sc_tr", Some(r.joints_sc_tr.clone())),
                ("joints_pa", Some(r.joints_pa.clone())),
                ("mesh", r.mesh.clone()),
                ("mesh_pa", r.mesh_pa.clone()),
            ]
        };
        for ((n, a), (_, b)) in figs(&ours).into_iter().zip(figs(&want)) {
            match (a, b) {
                (Some(a), Some(b)) => {
                    close(&format!("{name} {n} mean"), a.mean_mm, b.mean_mm);
                    close(&format!("{name} {n} auc"), a.auc, b.auc);
                }
                (None, None) => {}
                (a, b) => panic!("{name} {n}: ours {a:?} vs {b:?}"),
            }
        }
        close(&format!("{name} f5"), ours.f5, want.f5);
        close(&format!("{name} f15"), ours.f15, want.f15);
        close(&format!("{name} f5_pa"), ours.f5_pa, want.f5_pa);
        close(&format!("{name} f15_pa"), ours.f15_pa, want.f15_pa);
    }
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn metrics_match_committed_numpy_fixture() {
    check_file(&root().join("tests/fixtures/metrics/random.json"));
}

#[test]
fn metrics_match_fresh_numpy_run_when_available() {
    let has = Command::new("python3")
        .args(["-c", "import numpy, scipy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has {
        eprintln!("python3 with numpy and scipy not found: the committed fixture covers this");
        return;
    }
    let dir = std::env::temp_dir().join(format!("i2uv-eval-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for seed in [1u32, 2] {
        let out = dir.join(format!("seed{seed}.json"));
        let st = Command::new("python3")
            .arg(root().join("python/eval_check.py"))
            .args(["--seed", &seed.to_string(), "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(st.success(), "python/eval_check.py failed");
        check_file(&out);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn procrustes_recovers_a_similarity_and_perfect_predictions_score_one() {
    let gt: Vec<P3> = (0..21)
        .map(|i| {
            let t = i as f64;
            [
                0.03 * (t * 0.7).sin(),
                0.02 * (t * 1.3).cos(),
                0.5 + 0.01 * t.sqrt(),
            ]
        })
        .collect();
    // rotate 30° about z, scale 1.2, shift
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let pred: Vec<P3> = gt
        .iter()
        .map(|p| {
            [
                1.2 * (c * p[0] - s * p[1]) + 0.1,
                1.2 * (s * p[0] + c * p[1]),
                1.2 * p[2],
            ]
        })
        .collect();
    let (al, _) = metrics::align_w_scale(&gt, &pred);
    for (a, g) in al.iter().zip(&gt) {
        for k in 0..3 {
            assert!((a[k] - g[k]).abs() < 1e-7, "{a:?} vs {g:?}");
        }
    }
    let mut ev = Evaluator::new();
    ev.feed(&gt, &gt, &gt, &gt).unwrap();
    let r = ev.report().unwrap();
    assert!(r.joints.mean_mm.abs() < 1e-9 && (r.joints.auc - 1.0).abs() < 0.011);
    assert_eq!((r.f5, r.f15, r.f5_pa, r.f15_pa), (1.0, 1.0, 1.0, 1.0));
    assert!(Evaluator::new().report().is_err());
}

#[test]
fn depth_rendering_and_sr_scores() {
    use i2uv::eval::sr::{depth_map, score};
    use i2uv::hand::Intrinsics;
    let k = Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 16.0,
        cy: 16.0,
    };
    // a tilted square plane z = 0.5 + 0.2·x covering the view
    let pos = [
        [-0.1f32, -0.1, 0.48],
        [0.1, -0.1, 0.52],
        [0.1, 0.1, 0.52],
        [-0.1, 0.1, 0.48],
    ];
    let faces = [[0u32, 1, 2], [0, 2, 3]];
    let d = depth_map(&pos, &faces, &k, 32, 32);
    let mut n = 0;
    for y in 0..32 {
        for x in 0..32 {
            let z = d[y * 32 + x] as f64;
            if z == 0.0 {
                continue;
            }
            n += 1;
            // ray (x − cx)/fx · t ... intersects z = 0.5 + 0.2·X with X = (x − cx)·z/fx
            let a = (x as f64 - 16.0) / 100.0;
            let want = 0.5 / (1.0 - 0.2 * a);
            assert!((z - want).abs() < 1e-6, "pixel {x},{y}: {z} vs {want}");
        }
    }
    assert!(n > 300, "{n} pixels covered");
    let s = score(&d, [&d, &d, &d]);
    assert_eq!(s.coarse.rmse_mm, 0.0);
    assert!(s.fine.psnr.is_infinite());
    let shifted: Vec<f32> = d
        .iter()
        .map(|&z| if z > 0.0 { z + 0.002 } else { 0.0 })
        .collect();
    let s = score(&d, [&shifted, &d, &d]);
    assert!(
        (s.coarse.rmse_mm - 2.0).abs() < 1e-3,
        "{}",
        s.coarse.rmse_mm
    );
    let peak = d.iter().cloned().fold(0.0f32, f32::max) as f64;
    assert!((s.coarse.psnr - 10.0 * (peak * peak / 4e-6).log10()).abs() < 1e-3);
}
