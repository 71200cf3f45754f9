//! `i2uv eval` end to end on tiny datasets in both layouts (i2uv and FreiHAND), with untrained
//! weights: the report is complete and finite, the GT-as-prediction sanity check scores perfectly,
//! and `--dump-pred` writes FreiHAND's `[xyz, verts]`.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::process::Command;

use i2uv::eval::driver::read_dataset;
use i2uv::eval::metrics::{to_f64, Evaluator};
use i2uv::eval::sr::depth_map;
use i2uv::eval::Report;
use i2uv::hand::Intrinsics;
use i2uv::hand::{HandModel, HandPose, HandShape, Side};
use i2uv::model::weights::{write_tensor_file, Param};
use i2uv::model::{ModelConfig, Weights};
use image::{ImageBuffer, Luma, Rgb, RgbImage};

/// (vertices, joints) of one sample.
type Gt = (Vec<[f32; 3]>, Vec<[f32; 3]>);

const S: u32 = 64;
const K: [f32; 9] = [120.0, 0.0, 31.5, 0.0, 120.0, 31.5, 0.0, 0.0, 1.0];

fn tiny() -> ModelConfig {
    let mut c = ModelConfig::small();
    c.backbone_width = 8;
    c.input_size = 64;
    c.encoder_widths = [8; 5];
    c.decoder_widths = [8; 5];
    c.sr_widths = [8, 8];
    c
}

/// Two posed hands 0.5 m in front of the camera.
fn hands(model: &HandModel) -> Vec<Gt> {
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
            let w = posed
                .vertices
                .iter()
                .fold([0.0f32; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
            let n = posed.vertices.len() as f32;
            let verts: Vec<[f32; 3]> = posed
                .vertices
                .iter()
                .map(|v| [v[0] - w[0] / n, v[1] - w[1] / n, v[2] - w[2] / n + 0.5])
                .collect();
            let joints = model.regress(&verts).unwrap();
            (verts, joints)
        })
        .collect()
}

fn image(i: u32) -> RgbImage {
    RgbImage::from_fn(S, S, |x, y| {
        Rgb([(x * 4) as u8, (y * 4) as u8, (i * 90) as u8])
    })
}

fn write_i2uv(dir: &Path, data: &[Gt]) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    std::fs::write(
        dir.join("meta.json"),
        format!("{{\"count\": {}, \"size\": {S}}}", data.len()),
    )
    .unwrap();
    let n = data.len();
    let v = data[0].0.len();
    let flat = |f: &dyn Fn(&Gt) -> Vec<f32>| -> Vec<f32> { data.iter().flat_map(f).collect() };
    let mut t = BTreeMap::new();
    t.insert(
        "K".to_string(),
        Param {
            shape: vec![n, 3, 3],
            data: K.repeat(n),
        },
    );
    t.insert(
        "vertices".to_string(),
        Param {
            shape: vec![n, v, 3],
            data: flat(&|d| d.0.iter().flatten().copied().collect()),
        },
    );
    t.insert(
        "joints3d".to_string(),
        Param {
            shape: vec![n, 21, 3],
            data: flat(&|d| d.1.iter().flatten().copied().collect()),
        },
    );
    t.insert(
        "side".to_string(),
        Param {
            shape: vec![n],
            data: vec![0.0; n],
        },
    );
    write_tensor_file(&dir.join("labels/00000.safetensors"), &t, HashMap::new()).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let model = HandModel::generic().unwrap();
    let k = Intrinsics {
        fx: K[0] as f64,
        fy: K[4] as f64,
        cx: K[2] as f64,
        cy: K[5] as f64,
    };
    for (i, d) in data.iter().enumerate() {
        image(i as u32)
            .save(dir.join(format!("images/{i:08}.png")))
            .unwrap();
        let z = depth_map(&d.0, &model.template.faces, &k, S as usize, S as usize);
        let steps = ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(S, S, |x, y| {
            Luma([(z[(y * S + x) as usize] as f64 / i2uv::synth::DEPTH_UNIT).round() as u16])
        });
        steps.save(dir.join(format!("depth/{i:08}.png"))).unwrap();
    }
}

fn write_freihand(dir: &Path, data: &[Gt]) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    let k: Vec<[[f32; 3]; 3]> = data
        .iter()
        .map(|_| [[K[0], K[1], K[2]], [K[3], K[4], K[5]], [K[6], K[7], K[8]]])
        .collect();
    let xyz: Vec<_> = data.iter().map(|d| d.1.clone()).collect();
    let verts: Vec<_> = data.iter().map(|d| d.0.clone()).collect();
    std::fs::write(
        dir.join("evaluation_K.json"),
        serde_json::to_string(&k).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("evaluation_xyz.json"),
        serde_json::to_string(&xyz).unwrap(),
    )
    .unwrap();
    std::fs::write(
        dir.join("evaluation_verts.json"),
        serde_json::to_string(&verts).unwrap(),
    )
    .unwrap();
    for i in 0..data.len() {
        image(i as u32)
            .save(dir.join(format!("rgb/{i:08}.jpg")))
            .unwrap();
    }
}

#[test]
fn eval_command_on_both_layouts() {
    let model = HandModel::generic().unwrap();
    let data = hands(&model);
    let root = std::env::temp_dir().join(format!("i2uv-eval-{}", std::process::id()));
    let (a, b) = (root.join("i2uv"), root.join("freihand"));
    write_i2uv(&a, &data);
    write_freihand(&b, &data);
    let w = root.join("w.safetensors");
    Weights::init(&tiny(), 0).unwrap().save(&w, false).unwrap();

    // both readers give the GT back; GT as prediction scores perfectly
    for dir in [&a, &b] {
        let gt = read_dataset(dir).unwrap();
        assert_eq!(gt.len(), 2);
        let mut ev = Evaluator::new();
        for (s, d) in gt.iter().zip(&data) {
            assert_eq!(s.vertices.len(), d.0.len());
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

    let exe = env!("CARGO_BIN_EXE_i2uv");
    let mut reports = Vec::new();
    for dir in [&a, &b] {
        let pred = root.join("pred.json");
        let o = Command::new(exe)
            .args([
                "eval",
                "--weights",
                w.to_str().unwrap(),
                "--data",
                dir.to_str().unwrap(),
            ])
            .args(["--json", "--dump-pred", pred.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: Report = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(r.samples, 2);
        for f in [
            &r.joints,
            &r.joints_sc_tr,
            &r.joints_pa,
            r.mesh.as_ref().unwrap(),
            r.mesh_pa.as_ref().unwrap(),
        ] {
            assert!(
                f.mean_mm.is_finite() && (0.0..=1.0).contains(&f.auc),
                "{r:?}"
            );
        }
        let p: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&pred).unwrap()).unwrap();
        assert_eq!(p[0].as_array().unwrap().len(), 2);
        assert_eq!(p[0][0].as_array().unwrap().len(), 21);
        assert_eq!(p[1][0].as_array().unwrap().len(), data[0].0.len());
        reports.push(r);
    }
    // the same images, labels and weights: the same numbers in both layouts (JPEG aside)
    assert!((reports[0].joints_pa.mean_mm - reports[1].joints_pa.mean_mm).abs() < 5.0);

    // eval-sr on the i2uv dataset (depth maps rendered from the GT coarse mesh)
    let gt = read_dataset(&a).unwrap();
    assert!(gt.iter().all(|s| s.depth.is_some()));
    let o = Command::new(exe)
        .args([
            "eval-sr",
            "--weights",
            w.to_str().unwrap(),
            "--data",
            a.to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sr: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(sr["pixels"].as_u64().is_some(), "{sr}");
    let o = Command::new(exe)
        .args([
            "eval-sr",
            "--weights",
            w.to_str().unwrap(),
            "--data",
            b.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("depth"));

    // a folder that is no dataset is a clear error
    let o = Command::new(exe)
        .args([
            "eval",
            "--weights",
            w.to_str().unwrap(),
            "--data",
            root.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a dataset"));
    if std::env::var_os("I2UV_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
}
