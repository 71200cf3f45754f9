//! Training end to end: the whole-network gradient check against the f64 CPU backward,
//! over-fitting a few samples, exact resume, and the `train` command.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::ctx;
use i2uv::hand::HandModel;
use i2uv::model::weights::read_tensor_file;
use i2uv::train::augment::AugmentConfig;
use i2uv::train::checkpoint::{CHECKPOINT_FILE, EMA_WEIGHTS_FILE, SNAPSHOT_DIR, WEIGHTS_FILE};
use i2uv::train::log::{read_log, LogLine, LOG_FILE, PLOT_FILE};
use i2uv::train::loss::LossWeights;
use i2uv::train::net::Stage;
use i2uv::train::netcheck::{tiny_config, tiny_weights};
use i2uv::train::trainer::{TrainOptions, Trainer};

fn temp_dir(name: &str) -> PathBuf {
    common::fresh_path(&format!("train-test-{name}"))
}

/// Eight synthetic samples at S = 64 (seed 5), written once per test binary.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = temp_dir("data");
        common::write_synth(&dir, 5, 64, 8);
        dir
    })
}

fn options(out: PathBuf, batch: usize, epochs: u64) -> TrainOptions {
    TrainOptions {
        val_limit: 8,
        epochs,
        batch,
        warmup: 5,
        augment: None,
        ..common::train_options(dataset().to_path_buf().into(), out)
    }
}

#[test]
fn network_gradients_match_the_f64_cpu_backward() {
    let mut rng = common::rng(21);
    let rows = i2uv::train::netcheck::gradcheck(ctx(), &mut rng).expect("gradcheck");
    let table = i2uv::gradcheck::format_table(&rows);
    // Per stage, three rows of the forward (loss terms, supervised maps, loss), then one per
    // parameter tensor.
    let forward = |r: &&i2uv::gradcheck::GradCheckRow| {
        r.op.ends_with("/ loss")
            || r.op.ends_with("/ loss terms")
            || r.op.ends_with("/ supervised maps")
    };
    assert_eq!(rows.iter().filter(forward).count(), 6, "{table}");
    let tensors: Vec<_> = rows.iter().filter(|r| !forward(r)).collect();
    assert!(
        tensors.len() > 40,
        "only {} parameter tensors checked",
        tensors.len()
    );
    assert!(tensors.iter().any(|r| r.op.contains("srnet")));
    assert!(tensors.iter().any(|r| r.op.contains("encoder.layer4")));
    // One fixed bound for every row.
    assert!(rows
        .iter()
        .all(|r| r.tolerance == i2uv::train::netcheck::NETWORK_TOLERANCE));
    let failed: Vec<_> = rows.iter().filter(|r| !r.passed()).collect();
    assert!(failed.is_empty(), "{table}");
}

#[test]
fn overfitting_eight_samples_drops_the_loss_tenfold() {
    // S = 32 (the 64-pixel samples resized on load): the same test on a quarter of the pixels.
    let config = tiny_config(32);
    let weights = tiny_weights(&config, 3).unwrap();
    let mut opts = options(temp_dir("overfit"), 8, 800);
    // E_UV alone: E_verts and E_grad have floors at the coarse levels (a 4×4 map cannot hold
    // the mesh exactly), so their sum cannot fall tenfold even when the maps are memorised.
    opts.loss = LossWeights {
        uv: 1.0,
        grad: 0.0,
        verts: 0.0,
        joints: 0.0,
    };
    opts.lr = 8e-3;
    opts.warmup = 20;
    let mut t = Trainer::new(ctx(), &weights, HandModel::generic().unwrap(), opts).unwrap();
    assert_eq!(t.steps_per_epoch, 1);
    let first = t.train_step().unwrap().loss;
    let mut recent = Vec::new();
    for step in 1..800 {
        let loss = t.train_step().unwrap().loss;
        assert!(loss.is_finite(), "step {step}: loss {loss}");
        recent.push(loss);
        if recent.len() >= 5 {
            let last: f32 = recent[recent.len() - 5..].iter().sum::<f32>() / 5.0;
            if last * 10.0 <= first {
                eprintln!("loss {first} → {last} after {step} steps");
                return;
            }
        }
    }
    let last = recent.last().copied().unwrap_or(first);
    panic!("the loss fell from {first} to only {last} in 800 steps");
}

fn tensors(path: &Path) -> Vec<(String, Vec<f32>)> {
    let (_, t) = read_tensor_file(path).unwrap();
    t.into_iter().map(|(k, p)| (k, p.data)).collect()
}

#[test]
fn an_interrupted_and_resumed_run_equals_an_uninterrupted_one() {
    let config = tiny_config(64);
    let weights = tiny_weights(&config, 4).unwrap();
    let run_until = |out: PathBuf, max_steps: Option<u64>, time_limit, resume: bool| {
        let mut opts = options(out.clone(), 4, 3);
        opts.augment = Some(AugmentConfig::default());
        opts.ema = Some(0.9);
        opts.weight_decay = 1e-4;
        opts.max_steps = max_steps;
        opts.time_limit = time_limit;
        let mut t = Trainer::new(ctx(), &weights, HandModel::generic().unwrap(), opts).unwrap();
        if resume {
            t.resume(&out.join(CHECKPOINT_FILE)).unwrap();
        }
        t.run(|_| {}).unwrap();
        t.step
    };
    let run = |out: PathBuf, max_steps, resume| run_until(out, max_steps, None, resume);
    let whole = temp_dir("whole");
    assert_eq!(run(whole.clone(), None, false), 6);
    let split = temp_dir("split");
    assert_eq!(run(split.clone(), Some(4), false), 4);
    assert_eq!(run(split.clone(), None, true), 6);
    let timed = temp_dir("timed");
    let no_time = Some(std::time::Duration::ZERO);
    assert_eq!(
        run_until(timed.clone(), None, no_time, false),
        1,
        "stops at the first step end"
    );
    assert!(timed.join(CHECKPOINT_FILE).exists());
    assert_eq!(run(timed.clone(), None, true), 6);

    for (file, other) in [CHECKPOINT_FILE, WEIGHTS_FILE, EMA_WEIGHTS_FILE]
        .into_iter()
        .flat_map(|f| [(f, &split), (f, &timed)])
    {
        let (a, b) = (tensors(&whole.join(file)), tensors(&other.join(file)));
        assert_eq!(a.len(), b.len());
        for ((ka, va), (kb, vb)) in a.iter().zip(&b) {
            assert_eq!(ka, kb);
            let same = va.iter().zip(vb).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "{file}: tensor {ka} differs after resuming");
        }
    }
    let losses = |dir: &Path| -> Vec<(u64, f32)> {
        read_log(&dir.join(LOG_FILE))
            .unwrap()
            .into_iter()
            .filter_map(|l| match l {
                LogLine::Step(s) => Some((s.step, s.loss)),
                _ => None,
            })
            .collect()
    };
    assert_eq!(losses(&whole), losses(&split));
    assert_eq!(losses(&whole), losses(&timed));
    assert_eq!(losses(&whole).len(), 6);
    assert!(whole.join(PLOT_FILE).exists());
}

/// With an EMA, the averaged weights carry the same average of batch norm's running statistics
/// (not the raw weights' statistics, which belong to other weights): followed step by step
/// against an f64 average of the raw statistics.
#[test]
fn the_ema_weights_carry_averaged_running_statistics() {
    let config = tiny_config(64);
    let weights = tiny_weights(&config, 8).unwrap();
    let d = 0.7;
    let mut opts = options(temp_dir("ema-stats"), 4, 1);
    opts.ema = Some(d as f32);
    let mut t = Trainer::new(ctx(), &weights, HandModel::generic().unwrap(), opts).unwrap();
    let stats = |w: &i2uv::Weights| -> Vec<(String, Vec<f32>)> {
        w.params
            .iter()
            .filter(|(n, _)| n.ends_with(".running_mean") || n.ends_with(".running_var"))
            .map(|(n, p)| (n.clone(), p.data.clone()))
            .collect()
    };
    let start = stats(&t.weights(false).unwrap());
    assert!(start.len() >= 8, "only {} running statistics", start.len());
    let mut want: Vec<Vec<f64>> = start
        .iter()
        .map(|(_, v)| v.iter().map(|&x| x as f64).collect())
        .collect();
    for _ in 0..3 {
        t.train_step().unwrap();
        for ((_, raw), w) in stats(&t.weights(false).unwrap()).iter().zip(&mut want) {
            for (e, &x) in w.iter_mut().zip(raw) {
                *e = d * *e + (1.0 - d) * x as f64;
            }
        }
    }
    let raw = stats(&t.weights(false).unwrap());
    let averaged = stats(&t.weights(true).unwrap());
    for (((name, got), w), (_, r)) in averaged.iter().zip(&want).zip(&raw) {
        let want: Vec<f32> = w.iter().map(|&x| x as f32).collect();
        common::assert_close(name, got, &want, 1e-5);
        assert_ne!(got, r, "{name}: the average equals the raw statistics");
    }
}

#[test]
fn snapshots_keep_the_validated_weights_along_the_run() {
    let config = tiny_config(64);
    let weights = tiny_weights(&config, 9).unwrap();
    for ema in [Some(0.8f32), None] {
        let out = temp_dir(&format!("snapshots-{}", ema.is_some()));
        let mut opts = options(out.clone(), 4, 2);
        opts.ema = ema;
        opts.snapshot_every = Some(2);
        opts.checkpoint_every = 100;
        let mut t = Trainer::new(ctx(), &weights, HandModel::generic().unwrap(), opts).unwrap();
        t.run(|_| {}).unwrap();
        assert_eq!(t.step, 4);
        let dir = out.join(SNAPSHOT_DIR);
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["step-000002.safetensors", "step-000004.safetensors"]
        );
        // The last one is what the run ends with: its EMA weights with --ema, else its weights.
        let last = if ema.is_some() {
            EMA_WEIGHTS_FILE
        } else {
            WEIGHTS_FILE
        };
        let end = tensors(&dir.join(&names[1]));
        assert_eq!(end, tensors(&out.join(last)));
        let earlier = tensors(&dir.join(&names[0]));
        assert_eq!(earlier.len(), end.len());
        assert!(
            earlier.iter().zip(&end).any(|(a, b)| a.1 != b.1),
            "the snapshot of step 2 equals the end"
        );
        // Averaging the snapshots is what they are for: they load as one network.
        let loaded: Vec<i2uv::Weights> = names
            .iter()
            .map(|n| i2uv::Weights::load(&dir.join(n)).unwrap())
            .collect();
        let named: Vec<(&str, &i2uv::Weights)> =
            names.iter().map(String::as_str).zip(&loaded).collect();
        i2uv::Weights::average(&named).unwrap();
    }
}

#[test]
fn the_sr_stage_trains_srnet_only() {
    let config = tiny_config(64);
    let weights = tiny_weights(&config, 6).unwrap();
    let mut opts = options(temp_dir("sr"), 4, 1);
    opts.stage = Stage::Sr;
    let mut t = Trainer::new(ctx(), &weights, HandModel::generic().unwrap(), opts).unwrap();
    let before = t.weights(false).unwrap();
    let a = t.train_step().unwrap();
    let b = t.train_step().unwrap();
    assert!(a.loss.is_finite() && b.loss.is_finite());
    assert!(a.terms.contains_key("uv_sr") && a.terms.contains_key("verts_sr"));
    let after = t.weights(false).unwrap();
    for (name, p) in &after.params {
        let moved = p.data != before.params[name].data;
        let is_sr = name.starts_with("srnet.");
        // Running statistics of the encoder do not move either: it does not run.
        assert_eq!(moved, is_sr, "{name}: moved = {moved}");
    }
}

fn i2uv(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"))
        .args(args)
        .output()
        .expect("run i2uv")
}

#[test]
fn the_train_command_writes_a_run_and_resumes_it() {
    let out = temp_dir("cli");
    let data = dataset().to_str().unwrap().to_string();
    let out_s = out.to_str().unwrap().to_string();
    let base = [
        "train",
        "--config",
        "small",
        "--data",
        &data,
        "--val",
        &data,
        "--val-limit",
        "4",
        "--batch",
        "4",
        "--epochs",
        "2",
        "--out",
        &out_s,
    ];
    let first = i2uv(&[&base[..], &["--max-steps", "2", "--val-every", "1"]].concat());
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    for f in [CHECKPOINT_FILE, WEIGHTS_FILE, LOG_FILE, PLOT_FILE] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let log = read_log(&out.join(LOG_FILE)).unwrap();
    let vals: Vec<u64> = log
        .iter()
        .filter_map(|l| match l {
            LogLine::Val { val } if val.pa_mpjpe_mm.is_finite() => Some(val.step),
            _ => None,
        })
        .collect();
    assert_eq!(vals, [1, 2], "--val-every 1: one validation per step");
    // The weights load for inference.
    i2uv::model::Weights::load(&out.join(WEIGHTS_FILE)).unwrap();

    let again = i2uv(&base);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    for (bad, says) in [
        (&["--time-limit", "0"][..], "--time-limit"),
        (&["--time-limit", "nan"], "--time-limit"),
        (
            &["--backbone-width", "16", "--weights", "w.safetensors"],
            "--weights",
        ),
        (&["--backbone-width", "0"], "width"),
    ] {
        let elsewhere = temp_dir("cli-bad");
        let mut args = base.to_vec();
        let last = args.len() - 1;
        args[last] = elsewhere.to_str().unwrap();
        let refused = i2uv(&[&args[..], bad].concat());
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(!refused.status.success(), "{bad:?} was accepted");
        assert!(stderr.contains(says), "{bad:?}: {stderr}");
    }

    let resumed = i2uv(&[&base[..], &["--resume", "--max-steps", "1"]].concat());
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let steps = read_log(&out.join(LOG_FILE))
        .unwrap()
        .iter()
        .filter(|l| matches!(l, LogLine::Step(_)))
        .count();
    assert_eq!(steps, 3);

    // `bench train` on the run's weights: a timed step and a profile that accounts for every
    // dispatch, by stage and kernel (with the EMA `train --ema` keeps).
    let weights = out.join(WEIGHTS_FILE);
    let bench = i2uv(&[
        "bench",
        "train",
        "--weights",
        weights.to_str().unwrap(),
        "--data",
        &data,
        "--batch",
        "2",
        "--warmup",
        "0",
        "--iters",
        "1",
        "--ema",
        "0.9",
        "--json",
    ]);
    assert!(
        bench.status.success(),
        "{}",
        String::from_utf8_lossy(&bench.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&bench.stdout).unwrap();
    assert!(report["samples_per_s"].as_f64().unwrap() > 0.0);
    let profile = &report["profile"];
    let parts = profile["parts"].as_array().unwrap();
    let counted: u64 = parts
        .iter()
        .map(|p| p["dispatches"].as_u64().unwrap())
        .sum();
    assert_eq!(counted, profile["dispatches"].as_u64().unwrap());
    assert!(counted > 100, "{counted} dispatches");
    // The 3×3 weight gradient is dw3w on the Cpu profile, dw3 on the Gpu one (the command
    // picks its profile as this process does).
    let dw = match ctx().profile {
        i2uv::gpu::KernelProfile::Cpu => "conv2d_grad.wgsl::dw3w",
        i2uv::gpu::KernelProfile::Gpu => "conv2d_grad.wgsl::dw3",
    };
    for (stage, kernel) in [
        ("forward", "conv2d.wgsl::conv"),
        ("backward", dw),
        ("optimiser", "optim.wgsl::adam_step_ema_vec4"),
        ("optimiser", "optim.wgsl::ema_track_vec4"),
    ] {
        assert!(
            parts
                .iter()
                .any(|p| p["stage"] == stage && p["kernel"] == kernel),
            "no {stage} {kernel} in {parts:?}"
        );
    }
    let bad = i2uv(&["bench", "train", "--data", "/nonexistent/dir"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/dir"));

    let bad = i2uv(&[
        "train",
        "--data",
        "/nonexistent/dir",
        "--out",
        &out_s,
        "--resume",
    ]);
    assert!(!bad.status.success());
    let bad = i2uv(&[
        "train", "--data", &data, "--out", "/tmp/x", "--stage", "bogus",
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("stage"));
}

/// The engine's gradients against PyTorch autograd (python/make_grad_fixture.py, float64) on the
/// committed tiny18 parity fixture, batch norm in training mode.
#[test]
fn gradients_match_pytorch_autograd_on_the_tiny18_fixture() {
    use i2uv::gpu::{Recorder, Shape, Tensor};
    use i2uv::train::net::TrainNet;
    use i2uv::train::trainer::{record_affine_step, record_sr_step};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny18");
    let weights = i2uv::model::Weights::load(&dir.join("weights.safetensors")).unwrap();
    let (_, io) = read_tensor_file(&dir.join("io.safetensors")).unwrap();
    let (_, targets) = read_tensor_file(&dir.join("targets.safetensors")).unwrap();
    let (_, expected) = read_tensor_file(&dir.join("grads.safetensors")).unwrap();
    let upload = |p: &i2uv::model::weights::Param| {
        let s = match p.shape.as_slice() {
            [a, b, c, d] => Shape::new(*a, *b, *c, *d),
            _ => Shape::new(1, p.data.len(), 1, 1),
        };
        Tensor::from_data(ctx(), s, &p.data, "fixture").unwrap()
    };
    let model = HandModel::generic().unwrap();
    let fine = i2uv::hand::FineHand::new(&model).unwrap();
    let net = TrainNet::new(ctx(), &weights).unwrap();
    let mut pack = Recorder::new(ctx());
    net.record_pack(&mut pack, Stage::Affine).unwrap();
    net.record_pack(&mut pack, Stage::Sr).unwrap();
    pack.run().unwrap();
    let image = upload(&io["image"]);
    let gt_uv: Vec<Tensor> = (0..4)
        .map(|l| upload(&targets[&format!("gt_uv{l}")]))
        .collect();
    let masks: Vec<Tensor> = (0..4)
        .map(|l| upload(&targets[&format!("mask{l}")]))
        .collect();
    let n = image.shape().n;
    let v = model.template.vertex_count();
    let gt_v = upload(&targets["gt_vertices"])
        .reshaped(Shape::new(n, v, 3, 1))
        .unwrap();
    let mask_refs: Vec<&Tensor> = masks.iter().collect();
    let lw = LossWeights::default();

    let mut rec = Recorder::new(ctx());
    let step = record_affine_step(
        &mut rec,
        &net,
        &model.template,
        &model.rig.regressor,
        &mask_refs,
        &image,
        &gt_uv,
        &gt_v,
        lw,
        i2uv::ops::batch_norm_train::BnMode::Frozen,
    )
    .unwrap();
    rec.run().unwrap();
    let loss = step.total(&step.terms.download(ctx()).unwrap());
    let want = expected["loss.affine"].data[0];
    assert!(
        (loss - want).abs() <= 1e-4 * want.abs(),
        "loss {loss} vs PyTorch {want}"
    );
    let mut worst = (String::new(), 0.0f64);
    let mut compared = 0;
    let mut bad: Vec<String> = Vec::new();
    for (name, _, grad) in net.parameters(Stage::Affine) {
        let e = &expected[&format!("affine.{name}")].data;
        let g = grad.download(ctx()).unwrap();
        let rel = i2uv::cpu::relative_l2(&g, e);
        if rel > worst.1 {
            worst = (name.clone(), rel);
        }
        if rel > 1e-3 {
            bad.push(format!("{name}: {rel:.2e}"));
        }
        compared += 1;
    }
    assert!(
        bad.is_empty(),
        "gradients off against PyTorch:\n{}",
        bad.join("\n")
    );
    assert!(compared > 50);
    eprintln!(
        "affine: {compared} tensors, worst {} at {:.2e}",
        worst.0, worst.1
    );

    let sr_in = upload(&targets["sr_input"]);
    let fine_gt = upload(&targets["fine_gt_uv"]);
    let fine_mask = upload(&targets["fine_mask"]);
    let fv = fine.mesh.vertex_count();
    let fine_v = upload(&targets["fine_gt_vertices"])
        .reshaped(Shape::new(n, fv, 3, 1))
        .unwrap();
    let mut rec = Recorder::new(ctx());
    let step = record_sr_step(
        &mut rec,
        &net,
        &fine.mesh,
        &fine.regressor(&model),
        &fine_mask,
        &sr_in,
        &fine_gt,
        &fine_v,
        lw,
    )
    .unwrap();
    rec.run().unwrap();
    let loss = step.total(&step.terms.download(ctx()).unwrap());
    let want = expected["loss.sr"].data[0];
    assert!(
        (loss - want).abs() <= 1e-4 * want.abs(),
        "sr loss {loss} vs PyTorch {want}"
    );
    for (name, _, grad) in net.parameters(Stage::Sr) {
        let e = &expected[&format!("sr.{name}")].data;
        let g = grad.download(ctx()).unwrap();
        let rel = i2uv::cpu::relative_l2(&g, e);
        assert!(
            rel <= 1e-3,
            "{name}: relative error {rel:.2e} against PyTorch"
        );
    }
}
