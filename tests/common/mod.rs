//! Shared test set-up. GPU tests need an adapter: with none, they fail loudly (never skip).
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

use i2uv::cpu::{HostTensor, Rng};
use i2uv::{GpuContext, Shape, Tensor};

/// One context per test binary (device creation and shader compiles are not free).
pub fn ctx() -> &'static GpuContext {
    static CTX: OnceLock<GpuContext> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(e) => panic!(
            "GPU tests need an adapter (CI uses lavapipe: apt-get install mesa-vulkan-drivers): {e}"
        ),
    })
}

pub fn rng(seed: u64) -> Rng {
    Rng::new(seed)
}

/// A random host tensor, never zeros: values in [-1, 1) plus an offset to avoid sign symmetry.
pub fn random(shape: Shape, rng: &mut Rng) -> HostTensor {
    HostTensor::uniform(shape, -1.0, 1.0, rng)
}

pub fn upload(host: &HostTensor) -> Tensor {
    Tensor::from_host(ctx(), host, "test input").expect("upload")
}

/// An output tensor poisoned with NaN, so any element a kernel leaves unwritten fails the test.
pub fn poisoned(shape: Shape) -> Tensor {
    Tensor::filled(ctx(), shape, f32::NAN, "poisoned output").expect("allocate")
}

pub fn assert_close(what: &str, actual: &[f32], expected: &[f32], tolerance: f64) {
    if let Err(e) = i2uv::cpu::check_close(what, actual, expected, tolerance) {
        panic!("{e}");
    }
}

/// The inference forward of `weights` on the GPU, every output read back.
pub fn gpu_forward(
    weights: &i2uv::model::Weights,
    image: &HostTensor,
) -> i2uv::model::network::Outputs {
    let net = i2uv::model::HandNet::new(ctx(), weights).expect("network");
    let forward = net.plan(ctx(), image.shape.n, false).expect("plan");
    forward.run(ctx(), &image.data).expect("forward");
    forward.outputs(ctx()).expect("outputs")
}

/// A tiny network configuration (64-pixel input, 8 channels throughout) for end-to-end tests
/// that need weights but not a real hand.
pub fn tiny_config() -> i2uv::model::ModelConfig {
    let mut c = i2uv::model::ModelConfig::small();
    c.backbone = i2uv::model::Backbone::ResNet18;
    c.backbone_width = 8;
    c.input_size = 64;
    c.encoder_widths = [8; 5];
    c.decoder_widths = [8; 5];
    c.sr_widths = [8, 8];
    c
}

/// The `i2uv` command with `args`, not yet run (`.output()` or `.spawn()` it).
pub fn i2uv_command(args: &[&str]) -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"));
    c.args(args);
    c
}

/// Runs `i2uv args…`: (success, stdout, stderr).
pub fn run_i2uv(args: &[&str]) -> (bool, String, String) {
    let o = i2uv_command(args).output().expect("run i2uv");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A fresh, empty folder in the temp dir for this test process (`name` tells tests apart).
pub fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("i2uv-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create the temp dir");
    d
}

/// Removes a test's temp folder unless `I2UV_KEEP` is set.
pub fn remove_temp_dir(d: &std::path::Path) {
    if std::env::var_os("I2UV_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A path in the temp dir for this test process, removed if present and not created (for
/// writers that refuse an existing folder).
pub fn fresh_path(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("i2uv-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Writes `i2uv synth --seed SEED --size SIZE --count COUNT` (label shards of 4) to `dir`.
pub fn write_synth(dir: &std::path::Path, seed: u64, size: usize, count: u64) {
    use i2uv::data::format::partial_dir;
    use i2uv::synth::{write_dataset, DatasetFormat, Generator, SynthConfig, WriteOptions};
    let _ = std::fs::remove_dir_all(partial_dir(dir));
    let mut g = Generator::generic(ctx(), SynthConfig::new(seed, size)).expect("generator");
    let opts = WriteOptions {
        out: dir.to_path_buf(),
        count,
        format: DatasetFormat::I2uv,
        overwrite: false,
        shard_size: 4,
    };
    write_dataset(ctx(), &mut g, &opts, &mut |_, _| {}).expect("dataset");
}

/// A short training run of batch 2 on `data`, its options spelt out once for every test: two
/// epochs, lr 1e-3 after one warm-up step, augmentation on, no EMA, no validation.
pub fn train_options(
    data: i2uv::data::DataSpec,
    out: PathBuf,
) -> i2uv::train::trainer::TrainOptions {
    i2uv::train::trainer::TrainOptions {
        stage: i2uv::train::net::Stage::Affine,
        data,
        backgrounds: None,
        photo_rate: i2uv::synth::DEFAULT_PHOTO_RATE,
        synergy_rate: None,
        distractor_rate: None,
        edge_rate: None,
        val: None,
        val_limit: 0,
        epochs: 2,
        batch: 2,
        lr: 1e-3,
        min_lr_ratio: 0.1,
        warmup: 1,
        weight_decay: 0.0,
        ema: None,
        loss: i2uv::train::loss::LossWeights::default(),
        augment: Some(i2uv::train::augment::AugmentConfig::default()),
        seed: 1,
        out,
        checkpoint_every: 1000,
        max_steps: None,
        val_every: None,
        snapshot_every: None,
        time_limit: None,
        prefetch: i2uv::data::DEFAULT_PREFETCH,
    }
}
