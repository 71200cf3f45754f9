//! Widening a trained backbone (`model::widen_backbone`, `i2uv convert --backbone-width`): the
//! wider network computes what the narrow one did, in inference and in training mode, on the
//! CPU reference and on the GPU, and its copies of a channel are not alike.

mod common;

use common::*;
use i2uv::cpu::{relative_l2, HostTensor};
use i2uv::model::parity::OUTPUT_NAMES;
use i2uv::model::reference::{self, CpuNet, Tape};
use i2uv::model::{widen_backbone, Backbone, ModelConfig, Weights};
use i2uv::ops::batch_norm_train::BnMode;
use i2uv::Shape;

/// Random weights with batch-norm statistics away from (0, 1), so that copying them matters.
fn trained_like(backbone: Backbone, seed: u64) -> Weights {
    let mut config = tiny_config();
    config.backbone = backbone;
    let mut w = Weights::init(&config, seed).unwrap();
    let mut r = rng(seed + 100);
    for (key, p) in w.params.iter_mut() {
        if key.ends_with("running_var") {
            p.data.iter_mut().for_each(|v| *v = r.uniform(0.5, 2.0));
        } else if key.ends_with("running_mean") || key.ends_with("bn1.bias") {
            p.data.iter_mut().for_each(|v| *v = r.uniform(-0.2, 0.2));
        } else if key.ends_with("bn2.weight") {
            p.data.iter_mut().for_each(|v| *v = r.uniform(0.5, 1.5));
        }
    }
    w
}

fn image(config: &ModelConfig, batch: usize, seed: u64) -> HostTensor {
    let s = config.input_size;
    HostTensor::normal(Shape::new(batch, 3, s, s), 1.0, &mut rng(seed))
}

#[test]
fn widened_backbone_computes_the_same_outputs() {
    for (backbone, factor) in [
        (Backbone::ResNet18, 2),
        (Backbone::ResNet18, 3),
        (Backbone::ResNet50, 2),
    ] {
        let narrow = trained_like(backbone, 7);
        let width = factor * narrow.config.backbone_width;
        let wide = widen_backbone(&narrow, width, 1).unwrap();
        assert_eq!(wide.config.backbone_width, width);
        assert_eq!(
            wide.get("encoder.conv1.weight").unwrap().shape[0],
            width,
            "{backbone:?}"
        );
        let x = image(&narrow.config, 2, 3);
        let before = reference::forward(&narrow, &x).unwrap();
        let after = reference::forward(&wide, &x).unwrap();
        for key in OUTPUT_NAMES {
            let e = relative_l2(
                &after.get(key).unwrap().data,
                &before.get(key).unwrap().data,
            );
            assert!(
                e <= 1e-5,
                "{backbone:?} ×{factor} {key}: widened vs narrow relative L2 {e:.3e}"
            );
        }
    }
}

#[test]
fn widened_backbone_trains_from_the_same_point() {
    // In training mode batch norm normalises with the batch's statistics, which each copy of a
    // channel shares with its original.
    let narrow = trained_like(Backbone::ResNet18, 11);
    let wide = widen_backbone(&narrow, 2 * narrow.config.backbone_width, 2).unwrap();
    let x = image(&narrow.config, 3, 5);
    let maps = |w: &Weights| {
        let net = CpuNet::new(w);
        let mut tape = Tape::new(BnMode::Train);
        let input = tape
            .input(x.shape, x.data.iter().map(|&v| v as f64).collect())
            .unwrap();
        let uv = net.affine(&mut tape, input).unwrap();
        uv.iter().map(|&a| tape.host(a).data).collect::<Vec<_>>()
    };
    for (level, (a, b)) in maps(&wide).iter().zip(maps(&narrow)).enumerate() {
        let e = relative_l2(a, &b);
        assert!(e <= 1e-5, "I^{level} in training mode: relative L2 {e:.3e}");
    }
}

#[test]
fn gpu_runs_the_widened_network() {
    let narrow = trained_like(Backbone::ResNet18, 13);
    let wide = widen_backbone(&narrow, 2 * narrow.config.backbone_width, 3).unwrap();
    let x = image(&narrow.config, 1, 9);
    let gpu = gpu_forward(&wide, &x);
    let cpu = reference::forward(&narrow, &x).unwrap();
    for key in OUTPUT_NAMES {
        let e = relative_l2(&gpu.get(key).unwrap().data, &cpu.get(key).unwrap().data);
        assert!(e <= 1e-4, "{key}: GPU on widened vs CPU on narrow {e:.3e}");
    }
}

#[test]
fn copies_of_a_channel_split_its_readers_unevenly() {
    let narrow = trained_like(Backbone::ResNet18, 17);
    let c = narrow.config.backbone_width;
    let wide = widen_backbone(&narrow, 2 * c, 4).unwrap();
    // Batch-norm parameters are copied exactly.
    let (bn, bn2) = (
        narrow.get("encoder.layer1.0.bn1.weight").unwrap(),
        wide.get("encoder.layer1.0.bn1.weight").unwrap(),
    );
    assert_eq!(&bn2.data[..c], &bn.data[..]);
    assert_eq!(&bn2.data[c..], &bn.data[..]);
    // A reader's two shares sum to the original weight and differ from each other.
    let (p, q) = (
        narrow.get("encoder.layer1.0.conv2.weight").unwrap(),
        wide.get("encoder.layer1.0.conv2.weight").unwrap(),
    );
    let taps = 9;
    let mut uneven = 0;
    for o in 0..2 * c {
        for i in 0..c {
            for t in 0..taps {
                let original = p.data[((o % c) * c + i) * taps + t];
                let a = q.data[(o * 2 * c + i) * taps + t];
                let b = q.data[(o * 2 * c + c + i) * taps + t];
                assert!(
                    (a + b - original).abs() <= 1e-6 * original.abs().max(1e-3),
                    "shares {a} + {b} of {original}"
                );
                if (a - b).abs() > 0.01 * original.abs() {
                    uneven += 1;
                }
            }
        }
    }
    assert!(
        uneven > 2 * c * c * taps / 2,
        "only {uneven} of {} weights split unevenly",
        2 * c * c * taps
    );
    // Another seed, other shares.
    let other = widen_backbone(&narrow, 2 * c, 5).unwrap();
    assert_ne!(
        other.get("encoder.layer1.0.conv2.weight").unwrap().data,
        q.data
    );
}

#[test]
fn widths_that_are_not_multiples_are_errors() {
    let narrow = trained_like(Backbone::ResNet18, 19);
    let c = narrow.config.backbone_width;
    for width in [c + c / 2, c / 2, 0] {
        let e = widen_backbone(&narrow, width, 0).unwrap_err().to_string();
        assert!(
            e.contains(&format!("backbone width {width}")) && e.contains("multiple"),
            "{width}: {e}"
        );
    }
    // The same width is a copy.
    let same = widen_backbone(&narrow, c, 0).unwrap();
    assert_eq!(same.params, narrow.params);
}

#[test]
fn convert_widens_a_weights_file() {
    let dir = temp_dir("widen-cli");
    let narrow = trained_like(Backbone::ResNet18, 23);
    let (src, dst) = (dir.join("narrow.safetensors"), dir.join("wide.safetensors"));
    narrow.save(&src, false).unwrap();
    let (ok, out, err) = run_i2uv(&[
        "convert",
        src.to_str().unwrap(),
        "--backbone-width",
        "16",
        "--seed",
        "3",
        "--out",
        dst.to_str().unwrap(),
    ]);
    assert!(ok, "{out}\n{err}");
    assert!(out.contains("from base width 8 to 16"), "{out}");
    let wide = Weights::load(&dst).unwrap();
    assert_eq!(wide.params, widen_backbone(&narrow, 16, 3).unwrap().params);
    let (ok, _, err) = run_i2uv(&[
        "convert",
        src.to_str().unwrap(),
        "--backbone-width",
        "12",
        "--out",
        dir.join("bad.safetensors").to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("not a multiple"), "{err}");
    assert!(!dir.join("bad.safetensors").exists());
    remove_temp_dir(&dir);
}
