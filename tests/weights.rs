//! The weights format: names, shapes, metadata, f16, clear errors.

use std::collections::BTreeMap;
use std::path::PathBuf;

use i2uv::model::weights::{expected_shapes, read_tensor_file, write_tensor_file, Param};
use i2uv::model::{ModelConfig, Weights};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("i2uv-{}-{name}", std::process::id()))
}

fn fixture_keys() -> Vec<String> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny50/weights.safetensors"
    );
    let (_, params) = read_tensor_file(std::path::Path::new(path)).unwrap();
    params.keys().cloned().collect()
}

#[test]
fn names_equal_the_pytorch_state_dict() {
    let w = Weights::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny50/weights.safetensors"
    )))
    .unwrap();
    let mut ours: Vec<String> = expected_shapes(&w.config)
        .into_iter()
        .map(|(k, _)| k)
        .collect();
    ours.sort();
    assert_eq!(ours, fixture_keys());
    assert_eq!(w.config.backbone_width, 8);
}

#[test]
fn paper_config_has_the_documented_size() {
    let count: usize = expected_shapes(&ModelConfig::paper())
        .iter()
        .map(|(_, s)| s.iter().product::<usize>())
        .sum();
    // ResNet-50 without fc is 23.5 M; laterals, decoder and SRNet add the rest.
    assert!((40_000_000..60_000_000).contains(&count), "{count}");
}

#[test]
fn save_and_load_round_trip_f32_and_f16() {
    let w = Weights::init(&ModelConfig::small(), 3).unwrap();
    for half in [false, true] {
        let path = tmp(if half {
            "w16.safetensors"
        } else {
            "w32.safetensors"
        });
        w.save(&path, half).unwrap();
        let back = Weights::load(&path).unwrap();
        assert_eq!(back.config, w.config);
        for (k, p) in &w.params {
            let q = &back.params[k];
            assert_eq!(p.shape, q.shape);
            let tol = if half { 1e-3 } else { 0.0 };
            for (a, b) in p.data.iter().zip(&q.data) {
                assert!((a - b).abs() <= tol * a.abs().max(1e-3), "{k}: {a} vs {b}");
            }
        }
        std::fs::remove_file(path).unwrap();
    }
}

#[test]
fn f16_keeps_a_tensor_beyond_its_range_in_f32() {
    let mut w = Weights::init(&ModelConfig::small(), 5).unwrap();
    let key = "decoder.up.4.bn.running_var";
    let var = w.params.get_mut(key).unwrap();
    var.data[0] = 66_213.5; // beyond f16's largest finite value, 65 504
    var.data[1] = -1.0e6;
    assert_eq!(w.tensors_beyond_f16(), vec![key]);
    let path = tmp("w16-range.safetensors");
    w.save(&path, true).unwrap();
    let back = Weights::load(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    // The tensor beyond the range comes back exactly, the others rounded to f16.
    assert_eq!(back.params[key].data, w.params[key].data);
    let mut rounded = 0;
    for (k, p) in &w.params {
        let q = &back.params[k];
        assert!(q.data.iter().all(|x| x.is_finite()), "{k}");
        rounded += p.data.iter().zip(&q.data).filter(|(a, b)| a != b).count();
    }
    assert!(
        rounded > 1000,
        "{rounded} values rounded: the rest was not stored as f16"
    );
}

fn save_raw(params: &BTreeMap<String, Param>, config: &ModelConfig, name: &str) -> PathBuf {
    let path = tmp(name);
    write_tensor_file(&path, params, config.to_metadata()).unwrap();
    path
}

fn load_err(path: &PathBuf) -> String {
    let e = Weights::load(path).unwrap_err().to_string();
    std::fs::remove_file(path).ok();
    e
}

#[test]
fn bad_files_give_clear_errors() {
    let config = ModelConfig::small();
    let w = Weights::init(&config, 1).unwrap();

    let mut missing = w.params.clone();
    missing.remove("decoder.fuse.2.conv.weight");
    let e = load_err(&save_raw(&missing, &config, "missing.safetensors"));
    assert!(
        e.contains("missing tensor 'decoder.fuse.2.conv.weight'"),
        "{e}"
    );

    let mut extra = w.params.clone();
    extra.insert(
        "decoder.bogus".into(),
        Param {
            shape: vec![2],
            data: vec![1.0, 2.0],
        },
    );
    let e = load_err(&save_raw(&extra, &config, "extra.safetensors"));
    assert!(e.contains("unexpected tensor(s) decoder.bogus"), "{e}");

    let mut misshaped = w.params.clone();
    misshaped.insert(
        "lateral.3.bias".into(),
        Param {
            shape: vec![5],
            data: vec![0.0; 5],
        },
    );
    let e = load_err(&save_raw(&misshaped, &config, "shape.safetensors"));
    assert!(
        e.contains("'lateral.3.bias' has shape [5]") && e.contains("[64]"),
        "{e}"
    );

    let mut wrong_meta = config.clone();
    wrong_meta.decoder_widths[0] = 9;
    let e = load_err(&save_raw(&w.params, &wrong_meta, "meta.safetensors"));
    assert!(e.contains("decoder.up.0") || e.contains("has shape"), "{e}");

    let garbage = tmp("garbage.safetensors");
    std::fs::write(&garbage, b"not a safetensors file at all").unwrap();
    let e = load_err(&garbage);
    assert!(
        e.contains("garbage.safetensors") && e.contains("safetensors"),
        "{e}"
    );

    let e = Weights::load(std::path::Path::new("/nonexistent/w.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
}

#[test]
fn srnet_tensors_join_weights_trained_apart() {
    let affine = Weights::init(&ModelConfig::small(), 5).unwrap();
    let mut sr = Weights::init(&ModelConfig::small(), 6).unwrap();
    sr.config.template = "0123456789abcdef".into();
    let mut trained = affine.clone();
    trained.config.template = sr.config.template.clone();
    let joined = trained.with_srnet_from(&sr).unwrap();
    assert_eq!(joined.config, trained.config);
    let mut srnet = 0;
    for (key, p) in &joined.params {
        let from = if key.starts_with("srnet.") {
            srnet += 1;
            &sr.params[key]
        } else {
            &affine.params[key]
        };
        assert_eq!(p, from, "{key}");
    }
    assert_eq!(srnet, 6, "3 convs, weight and bias each");
    // Seeds 5 and 6 differ, so the SRNet tensors really came from the other file.
    assert_ne!(
        joined.params["srnet.conv1.weight"],
        affine.params["srnet.conv1.weight"]
    );

    // SRNet from random weights (template none) joins too; other templates, widths or S do not.
    assert!(trained.with_srnet_from(&affine).is_ok());
    let mut other_template = sr.clone();
    other_template.config.template = "fedcba9876543210".into();
    assert!(trained.with_srnet_from(&other_template).is_err());
    let mut wider = ModelConfig::small();
    wider.sr_widths = [16, 8];
    let narrow = Weights::init(&wider, 7).unwrap();
    let err = affine.with_srnet_from(&narrow).unwrap_err().to_string();
    assert!(err.contains("SRNet widths"), "{err}");
    let mut bigger = ModelConfig::small();
    bigger.input_size = 256;
    let err = affine
        .with_srnet_from(&Weights::init(&bigger, 8).unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("input sizes"), "{err}");
}

#[test]
fn averaging_gives_the_element_wise_mean_of_one_network() {
    let mut a = Weights::init(&ModelConfig::small(), 11).unwrap();
    a.config.template = "0123456789abcdef".into();
    let mut b = Weights::init(&a.config, 12).unwrap();
    let mut c = Weights::init(&a.config, 13).unwrap();
    // Batch-norm statistics away from (0, 1), so that they are averaged as well.
    for (w, v) in [(&mut b, 0.5f32), (&mut c, 3.0)] {
        for (key, p) in w.params.iter_mut() {
            if key.ends_with("running_var") {
                p.data.iter_mut().for_each(|x| *x = v);
            }
        }
    }
    let mean = Weights::average(&[("a", &a), ("b", &b), ("c", &c)]).unwrap();
    assert_eq!(mean.config, a.config);
    assert_eq!(mean.params.len(), a.params.len());
    let mut random = 0;
    for (key, p) in &mean.params {
        let (pa, pb, pc) = (&a.params[key], &b.params[key], &c.params[key]);
        assert_eq!(p.shape, pa.shape, "{key}");
        for i in 0..p.data.len() {
            let want = ((pa.data[i] as f64 + pb.data[i] as f64 + pc.data[i] as f64) / 3.0) as f32;
            assert_eq!(p.data[i], want, "{key}[{i}]");
        }
        // Where the seeds made the inputs differ (convs), the mean is neither of them.
        if pa.data != pb.data {
            assert!(p.data != pa.data && p.data != pb.data, "{key}");
            random += 1;
        }
    }
    assert!(random >= 80, "only {random} tensors were random");
    let var = &mean.params["decoder.fuse.0.bn.running_var"].data;
    assert!(
        var.iter().all(|&v| (v - 1.5).abs() < 1e-6),
        "{:?}",
        &var[..4]
    );

    // One file is itself; a file averaged with itself too.
    assert_eq!(Weights::average(&[("a", &a)]).unwrap().params, a.params);
    assert_eq!(
        Weights::average(&[("a", &a), ("a again", &a)])
            .unwrap()
            .params,
        a.params
    );
}

#[test]
fn averaging_refuses_different_networks_and_templates() {
    let a = Weights::init(&ModelConfig::small(), 1).unwrap();
    let err = Weights::average(&[]).unwrap_err().to_string();
    assert!(err.contains("no weights"), "{err}");

    let mut other_template = a.clone();
    other_template.config.template = "fedcba9876543210".into();
    let err = Weights::average(&[
        ("first.safetensors", &a),
        ("second.safetensors", &other_template),
    ])
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("second.safetensors") && err.contains("template"),
        "{err}"
    );

    let wider = ModelConfig::named_with_width("small", Some(64)).unwrap();
    let narrow = ModelConfig::named_with_width("small", Some(32)).unwrap();
    let (w64, w32) = (
        Weights::init(&wider, 2).unwrap(),
        Weights::init(&narrow, 3).unwrap(),
    );
    let err = Weights::average(&[("w32", &w32), ("w64", &w64)])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("w64") && err.contains("width 64") && err.contains("width 32"),
        "{err}"
    );
}

/// `i2uv convert INPUTS... --out OUT`.
fn convert(inputs: &[&PathBuf], out: &PathBuf) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"))
        .arg("convert")
        .args(inputs)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn convert_writes_the_mean_of_several_files() {
    let (a, b) = (
        Weights::init(&ModelConfig::small(), 21).unwrap(),
        Weights::init(&ModelConfig::small(), 22).unwrap(),
    );
    let (pa, pb, out) = (
        tmp("avg-a.safetensors"),
        tmp("avg-b.safetensors"),
        tmp("avg.safetensors"),
    );
    a.save(&pa, false).unwrap();
    b.save(&pb, true).unwrap();
    let run = convert(&[&pa, &pb], &out);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("averaged 2 weights files"));
    // b went through f16, so the mean is of what b's file holds.
    let b16 = Weights::load(&pb).unwrap();
    let want = Weights::average(&[("a", &a), ("b", &b16)]).unwrap();
    assert_eq!(Weights::load(&out).unwrap().params, want.params);

    // A file of another network is refused by name, and nothing is written.
    let other = tmp("avg-other.safetensors");
    let w32 = ModelConfig::named_with_width("small", Some(32)).unwrap();
    Weights::init(&w32, 23)
        .unwrap()
        .save(&other, false)
        .unwrap();
    let refused = tmp("avg-refused.safetensors");
    let run = convert(&[&pa, &other], &refused);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("avg-other"), "{err}");
    assert!(!refused.exists());
    for p in [pa, pb, out, other] {
        std::fs::remove_file(p).ok();
    }
}
