//! The GPU network against PyTorch (committed fixtures) and against the CPU forward.

mod common;

use std::path::PathBuf;

use common::*;
use i2uv::cpu::{relative_l2, HostTensor};
use i2uv::model::parity::{check_fixture as check_fixture_dir, to_host, OUTPUT_NAMES};
use i2uv::model::reference;
use i2uv::model::weights::read_tensor_file;
use i2uv::model::{ModelConfig, Weights};
use i2uv::Shape;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn check_fixture(name: &str) {
    let dir = fixture(name);
    for (key, e) in check_fixture_dir(ctx(), &dir).unwrap() {
        eprintln!("{name} {key}: GPU vs PyTorch relative L2 {e:.2e}");
        assert!(
            e <= 1e-4,
            "{name} {key}: GPU vs PyTorch relative L2 {e:.3e} > 1e-4"
        );
    }
    // The CPU forward (references only, BN unfolded) against PyTorch too.
    let weights = Weights::load(&dir.join("weights.safetensors")).unwrap();
    let (_, io) = read_tensor_file(&dir.join("io.safetensors")).unwrap();
    let image = to_host(&io["image"], "image").unwrap();
    let cpu = reference::forward(&weights, &image).unwrap();
    for key in OUTPUT_NAMES {
        let c = relative_l2(&cpu.get(key).unwrap().data, &io[key].data);
        assert!(
            c <= 1e-5,
            "{name} {key}: CPU forward vs PyTorch relative L2 {c:.3e} > 1e-5"
        );
    }
}

#[test]
fn tiny_resnet18_matches_pytorch() {
    check_fixture("tiny18");
}

#[test]
fn tiny_resnet50_matches_pytorch() {
    check_fixture("tiny50");
}

#[test]
fn small_config_matches_cpu_forward() {
    let mut weights = Weights::init(&ModelConfig::small(), 7).unwrap();
    // Non-trivial batch-norm statistics, so folding is really exercised.
    let mut r = rng(8);
    for (key, p) in weights.params.iter_mut() {
        if key.ends_with("running_var") {
            p.data.iter_mut().for_each(|v| *v = r.uniform(0.5, 2.0));
        } else if key.ends_with("running_mean") || key.contains("bn") && key.ends_with("bias") {
            p.data.iter_mut().for_each(|v| *v = r.uniform(-0.2, 0.2));
        }
    }
    let image = HostTensor::normal(Shape::new(1, 3, 128, 128), 1.0, &mut r);
    let gpu = gpu_forward(&weights, &image);
    let cpu = reference::forward(&weights, &image).unwrap();
    for key in OUTPUT_NAMES {
        let e = relative_l2(&gpu.get(key).unwrap().data, &cpu.get(key).unwrap().data);
        assert!(
            e <= 1e-4,
            "small {key}: GPU vs CPU forward relative L2 {e:.3e}"
        );
    }
}

#[test]
fn run_command_writes_every_output() {
    let dir = fixture("tiny18");
    let out = std::env::temp_dir().join(format!("i2uv-run-{}.safetensors", std::process::id()));
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"))
        .args(["run", "--weights"])
        .arg(dir.join("weights.safetensors"))
        .arg("--input")
        .arg(dir.join("io.safetensors"))
        .arg("--output")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let (_, got) = read_tensor_file(&out).unwrap();
    let (_, expected) = read_tensor_file(&dir.join("io.safetensors")).unwrap();
    for key in OUTPUT_NAMES {
        let e = relative_l2(&got[key].data, &expected[key].data);
        assert!(e <= 1e-4, "{key}: {e:.3e}");
    }
    std::fs::remove_file(out).unwrap();
}
