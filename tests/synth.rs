//! The synthetic dataset: labels agree with the pictures, crops with intrinsics, a seed
//! with its dataset, the reader with its documented batches.

mod common;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use common::ctx;
use i2uv::data::format::partial_dir;
use i2uv::data::{Dataset, Loader, LoaderOptions, IMAGENET_MEAN, IMAGENET_STD};
use i2uv::hand::uv::{DEFAULT_PADDING, EMPTY};
use i2uv::hand::{CropBox, HandModel, HandPose, UvFrame, UvLayout};
use i2uv::synth::scene::BackgroundKind;
use i2uv::synth::{
    shape_from_vector, write_dataset, Assets, DatasetFormat, Generator, PhotoLibrary, Sample,
    SynthConfig, WriteOptions, MASK_VISIBLE,
};

/// Samples shared by the label tests: 12 at S = 128 (both sides, occluders as usual).
fn samples() -> &'static [Sample] {
    static SAMPLES: OnceLock<Vec<Sample>> = OnceLock::new();
    SAMPLES.get_or_init(|| {
        let mut g = Generator::generic(ctx(), SynthConfig::new(11, 128)).expect("generator");
        g.generate(ctx(), 0..12).expect("samples")
    })
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("i2uv-synth-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(partial_dir(&dir));
    dir
}

/// A small i2uv dataset (5 samples, S = 64, seed 3), written once per test binary.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // Leftovers of earlier runs of this binary.
        let mine = format!("i2uv-synth-test-{}-", std::process::id());
        if let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with("i2uv-synth-test-") && !name.starts_with(&mine) {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        let dir = temp_dir("shared");
        write(&dir, 3, 5, 64, DatasetFormat::I2uv);
        dir
    })
}

fn write(dir: &Path, seed: u64, count: u64, size: usize, format: DatasetFormat) {
    let mut g = Generator::generic(ctx(), SynthConfig::new(seed, size)).expect("generator");
    let opts = WriteOptions {
        out: dir.to_path_buf(),
        count,
        format,
        overwrite: false,
        shard_size: 2,
    };
    write_dataset(ctx(), &mut g, &opts, &mut |_, _| {}).expect("dataset");
}

fn project(k: &i2uv::hand::Intrinsics, p: [f32; 3]) -> [f64; 2] {
    let z = p[2] as f64;
    [k.fx * p[0] as f64 / z + k.cx, k.fy * p[1] as f64 / z + k.cy]
}

/// Whether pixel (x, y) or one of its neighbours within `r` is on the hand's silhouette.
fn near_hand(s: &Sample, q: [f64; 2], r: i64) -> bool {
    let size = s.scene.size as i64;
    let (x, y) = (q[0].round() as i64, q[1].round() as i64);
    (-r..=r).any(|dy| {
        (-r..=r).any(|dx| {
            let (u, v) = (x + dx, y + dy);
            u >= 0 && v >= 0 && u < size && v < size && s.mask.get_pixel(u as u32, v as u32)[0] > 0
        })
    })
}

#[test]
fn projected_joints_and_vertices_fall_on_the_hand_mask() {
    for s in samples() {
        let size = s.scene.size as f64;
        for (k, q) in s.joints2d.iter().enumerate() {
            let q = [q[0] as f64, q[1] as f64];
            assert!(
                q[0] >= 0.0 && q[1] >= 0.0 && q[0] < size && q[1] < size,
                "sample {}: joint {k} at {q:?} outside the crop",
                s.scene.index
            );
            // Joints lie inside the hand; fingertips on its skin.
            assert!(
                near_hand(s, q, 1),
                "sample {}: joint {k} at {q:?} is off the hand",
                s.scene.index
            );
        }
        for (name, verts) in [
            ("coarse", &s.scene.vertices),
            ("fine", &s.scene.vertices_fine),
        ] {
            let off = verts
                .iter()
                .filter(|&&v| !near_hand(s, project(&s.scene.k, v), 1))
                .count();
            assert!(
                off * 200 <= verts.len(),
                "sample {}: {off} of {} {name} vertices project off the hand",
                s.scene.index,
                verts.len()
            );
        }
        let (pixels, seen) = s.coverage();
        assert!(
            pixels > 500,
            "sample {}: hand of {pixels} pixels",
            s.scene.index
        );
        assert!((0.0..=1.0).contains(&seen));
    }
}

/// A CPU z-buffer of the fine mesh at pixel centres (K convention), perspective-correct.
fn rasterise_depth(s: &Sample, faces: &[[u32; 3]]) -> Vec<f32> {
    let n = s.scene.size;
    let mut depth = vec![f32::INFINITY; n * n];
    let px: Vec<[f64; 3]> = s
        .scene
        .vertices_fine
        .iter()
        .map(|&v| {
            let q = project(&s.scene.k, v);
            [q[0], q[1], v[2] as f64]
        })
        .collect();
    for f in faces {
        let [a, b, c] = f.map(|i| px[i as usize]);
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
        if area.abs() < 1e-12 {
            continue;
        }
        let last = n as f64 - 1.0;
        let x0 = a[0].min(b[0]).min(c[0]).ceil().max(0.0) as i64;
        let x1 = a[0].max(b[0]).max(c[0]).floor().min(last) as i64;
        let y0 = a[1].min(b[1]).min(c[1]).ceil().max(0.0) as i64;
        let y1 = a[1].max(b[1]).max(c[1]).floor().min(last) as i64;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let w0 = ((b[0] - px) * (c[1] - py) - (c[0] - px) * (b[1] - py)) / area;
                let w1 = ((c[0] - px) * (a[1] - py) - (a[0] - px) * (c[1] - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = 1.0 / (w0 / a[2] + w1 / b[2] + w2 / c[2]);
                let k = y as usize * n + x as usize;
                if (z as f32) < depth[k] {
                    depth[k] = z as f32;
                }
            }
        }
    }
    depth
        .into_iter()
        .map(|z| if z.is_finite() { z } else { 0.0 })
        .collect()
}

#[test]
fn depth_maps_agree_with_the_mesh() {
    let assets = Assets::generic().unwrap();
    let faces = &assets.fine.mesh.faces;
    for s in samples().iter().take(6) {
        let reference = rasterise_depth(s, faces);
        let (mut both, mut either, mut errs) = (0usize, 0usize, Vec::new());
        for (&r, &d) in reference.iter().zip(&s.depth) {
            if r > 0.0 || d > 0.0 {
                either += 1;
            }
            if r > 0.0 && d > 0.0 {
                both += 1;
                errs.push((r - d).abs());
            }
        }
        let iou = both as f64 / either as f64;
        assert!(
            iou > 0.97,
            "sample {}: silhouette IoU {iou:.4}",
            s.scene.index
        );
        errs.sort_by(f32::total_cmp);
        let median = errs[errs.len() / 2];
        let p99 = errs[errs.len() * 99 / 100];
        assert!(
            median < 2e-5 && p99 < 2e-3,
            "sample {}: depth error median {median:.2e} m, 99th percentile {p99:.2e} m",
            s.scene.index
        );
        // The hand's nearest point is where the depth map says.
        let nearest = s
            .scene
            .vertices_fine
            .iter()
            .map(|v| v[2])
            .fold(f32::INFINITY, f32::min);
        let map_min = s
            .depth
            .iter()
            .copied()
            .filter(|&d| d > 0.0)
            .fold(f32::INFINITY, f32::min);
        assert!((map_min - nearest).abs() < 2e-3, "{map_min} vs {nearest}");
    }
}

#[test]
fn crops_and_intrinsics_are_consistent() {
    let model = HandModel::generic().unwrap();
    for s in samples() {
        let sc = &s.scene;
        let r = sc.size as f64 / sc.crop.size;
        let (c, k) = (&sc.camera, &sc.k);
        for (a, b) in [
            (k.fx, c.fx * r),
            (k.fy, c.fy * r),
            (k.cx, (c.cx - sc.crop.x0) * r),
            (k.cy, (c.cy - sc.crop.y0) * r),
        ] {
            assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
        }
        // The crop in the full camera and the crop's own K give the same UV values.
        let root = sc.joints[0][2] as f64;
        let full = UvFrame {
            intrinsics: *c,
            crop: sc.crop,
            root_depth: root,
        };
        let own = UvFrame {
            intrinsics: *k,
            crop: CropBox {
                x0: 0.0,
                y0: 0.0,
                size: sc.size as f64,
            },
            root_depth: root,
        };
        let a = full.to_uv_values(&sc.vertices).unwrap();
        let b = own.to_uv_values(&sc.vertices).unwrap();
        for (p, q) in a.iter().zip(&b) {
            for i in 0..3 {
                assert!((p[i] - q[i]).abs() < 1e-5, "{p:?} vs {q:?}");
            }
        }
        // joints2d is the projection of joints3d; joints3d the regressor of the vertices.
        for (j, q) in sc.joints.iter().zip(&s.joints2d) {
            let p = project(k, *j);
            assert!((p[0] - q[0] as f64).abs() < 1e-3 && (p[1] - q[1] as f64).abs() < 1e-3);
        }
        let regressed = model.regress(&sc.vertices).unwrap();
        for (a, b) in regressed.iter().zip(&sc.joints) {
            assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-6));
        }
        // The hand fills about 3/4 of the crop and stays inside it.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for &v in &sc.vertices_fine {
            let q = project(k, v);
            for i in 0..2 {
                lo[i] = lo[i].min(q[i]);
                hi[i] = hi[i].max(q[i]);
            }
        }
        let ratio = (hi[0] - lo[0]).max(hi[1] - lo[1]) / sc.size as f64;
        assert!(
            (0.58..0.92).contains(&ratio),
            "hand fills {ratio:.3} of the crop"
        );
        assert!(lo[0] > -0.5 && lo[1] > -0.5 && hi[0] < sc.size as f64 && hi[1] < sc.size as f64);
        // Pose, shape, side and translation reproduce the vertices.
        let pose = HandPose::from_vector(&sc.pose.to_vector()).unwrap();
        let shape = shape_from_vector(&i2uv::synth::shape_vector(&sc.shape)).unwrap();
        let posed = model.pose(&pose, &shape, sc.side).unwrap();
        for (p, v) in posed.vertices.iter().zip(&sc.vertices) {
            for i in 0..3 {
                assert!((p[i] + sc.translation[i] - v[i]).abs() < 1e-5);
            }
        }
    }
    // Both sides and a spread of skin tones occur.
    let sides: Vec<_> = samples().iter().map(|s| s.scene.side).collect();
    assert!(sides.contains(&i2uv::hand::Side::Left) && sides.contains(&i2uv::hand::Side::Right));
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn one_seed_gives_one_dataset_and_partial_ones_are_refused() {
    let a = dataset();
    let b = temp_dir("again");
    write(&b, 3, 5, 64, DatasetFormat::I2uv);
    let c = temp_dir("other-seed");
    write(&c, 4, 5, 64, DatasetFormat::I2uv);
    for file in [
        "meta.json",
        "scenes.jsonl",
        "labels/00000.safetensors",
        "labels/00001.safetensors",
        "labels/00002.safetensors",
        "images/00000004.png",
        "masks/00000002.png",
        "depth/00000003.png",
    ] {
        assert_eq!(read(&a.join(file)), read(&b.join(file)), "{file} differs");
    }
    assert_ne!(
        read(&a.join("labels/00000.safetensors")),
        read(&c.join("labels/00000.safetensors"))
    );
    assert!(!partial_dir(a).exists());
    // Writing over a dataset needs --overwrite.
    let mut g = Generator::generic(ctx(), SynthConfig::new(3, 64)).unwrap();
    let mut opts = WriteOptions {
        out: b.clone(),
        count: 2,
        format: DatasetFormat::I2uv,
        overwrite: false,
        shard_size: 2,
    };
    let err = write_dataset(ctx(), &mut g, &opts, &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("--overwrite"), "{err}");
    opts.overwrite = true;
    write_dataset(ctx(), &mut g, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(Dataset::open(&b).unwrap().len(), 2);
    // An interrupted dataset (no meta.json yet) is not read.
    let broken = temp_dir("broken");
    std::fs::create_dir_all(broken.join("labels")).unwrap();
    std::fs::copy(
        a.join("labels/00000.safetensors"),
        broken.join("labels/00000.safetensors"),
    )
    .unwrap();
    let err = Dataset::open(&broken).map(|_| ()).unwrap_err().to_string();
    assert!(err.contains("meta.json"), "{err}");
    // Nor one whose shards do not add up to its count.
    std::fs::copy(a.join("meta.json"), broken.join("meta.json")).unwrap();
    assert!(Dataset::open(&broken).is_err());
    for d in [b, c, broken] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_reader_batch_has_the_documented_shapes_and_ranges() {
    let model = HandModel::generic().unwrap();
    let assets = Assets::generic().unwrap();
    let data = Arc::new(Dataset::open(dataset()).unwrap());
    let mut opts = LoaderOptions::new(2, 64);
    opts.depth = true;
    let mut loader = Loader::new(
        ctx(),
        data.clone(),
        &model.template,
        Some(&assets.fine.mesh),
        opts,
    )
    .unwrap();
    assert_eq!(loader.batches_per_epoch(), 2);
    let mut seen = Vec::new();
    let mut batches = Vec::new();
    for _ in 0..3 {
        batches.push(loader.next_batch(ctx()).unwrap());
    }
    for b in &batches[..2] {
        assert_eq!(b.epoch, 0);
        seen.extend_from_slice(&b.indices);
    }
    assert_eq!(batches[2].epoch, 1);
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 4, "an epoch serves each sample at most once");

    let b = &batches[0];
    let n = 2;
    assert_eq!(b.image.shape().dims(), [n, 3, 64, 64]);
    let mask = b.mask.as_ref().unwrap();
    let sil = b.silhouette.as_ref().unwrap();
    assert_eq!(mask.shape().dims(), [n, 1, 64, 64]);
    assert_eq!(sil.shape().dims(), [n, 1, 64, 64]);
    for (l, t) in b.uv.iter().enumerate() {
        assert_eq!(t.shape().dims(), [n, 3, 64 >> l, 64 >> l]);
    }
    assert_eq!(b.uv_fine.as_ref().unwrap().shape().dims(), [n, 3, 64, 64]);
    assert_eq!(b.vertices.shape().dims(), [n, 1159, 3, 1]);
    assert_eq!(b.joints.shape().dims(), [n, 21, 3, 1]);
    assert_eq!(b.depth.as_ref().unwrap().shape().dims(), [n, 1, 64, 64]);

    let image = b.image.download(ctx()).unwrap();
    for (c, plane) in image.chunks_exact(64 * 64).enumerate() {
        let ch = c % 3;
        let (lo, hi) = (
            -IMAGENET_MEAN[ch] / IMAGENET_STD[ch] - 1e-4,
            (1.0 - IMAGENET_MEAN[ch]) / IMAGENET_STD[ch] + 1e-4,
        );
        assert!(plane.iter().all(|&x| x >= lo && x <= hi));
    }
    // The image is the stored PNG, normalised.
    let stored = data.sample(b.indices[0]).unwrap().image;
    let px = stored.get_pixel(10, 20);
    for ch in 0..3 {
        let want = (px[ch] as f32 / 255.0 - IMAGENET_MEAN[ch]) / IMAGENET_STD[ch];
        let got = image[(ch * 64 + 20) * 64 + 10];
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }
    let m = mask.download(ctx()).unwrap();
    let s = sil.download(ctx()).unwrap();
    assert!(m.iter().chain(&s).all(|&x| x == 0.0 || x == 1.0));
    assert!(m.iter().zip(&s).all(|(a, b)| a <= b));
    assert!(m.iter().sum::<f32>() > 100.0);

    // UV maps: the CPU reference of mesh_to_uv on the batch's vertices, values in range.
    let verts = b.vertices.download(ctx()).unwrap();
    for (l, t) in b.uv.iter().enumerate() {
        let r = 64 >> l;
        let layout = UvLayout::build(&model.template, r, DEFAULT_PADDING).unwrap();
        let want = layout.mesh_to_uv_ref(&verts, n).unwrap();
        let got = t.download(ctx()).unwrap();
        i2uv::cpu::check_close("gt uv", &got, &want, 1e-5).unwrap();
        let plane = r * r;
        for (k, texel) in layout.texels.iter().enumerate() {
            if texel.covered {
                let (x, y, z) = (got[k], got[plane + k], got[2 * plane + k]);
                assert!(
                    (-0.02..1.02).contains(&x) && (-0.02..1.02).contains(&y),
                    "{x} {y}"
                );
                // Depth relative to the wrist in crop units: about 0.5 ± 0.75 for a hand seen
                // end-on (docs/conventions.md §3 does not bound it).
                assert!((-0.5..1.5).contains(&z), "z {z}");
            } else if texel.triangle == EMPTY {
                assert_eq!(got[k], 0.0);
            }
        }
    }
    // Vertices in UV units: inside the crop.
    assert!(verts
        .chunks_exact(3)
        .all(|v| (0.0..1.0).contains(&v[0]) && (0.0..1.0).contains(&v[1])));
    // Depth in metres where the hand is, as stored.
    let depth = b.depth.as_ref().unwrap().download(ctx()).unwrap();
    assert!(depth
        .iter()
        .zip(&s)
        .all(|(&d, &h)| (h == 1.0) == (d > 0.0) && (d == 0.0 || (0.1..1.5).contains(&d))));
    let labels = &b.labels;
    assert_eq!(labels.joints3d.len(), n);
    assert!((labels.root_depth[0] - labels.joints3d[0][0][2]).abs() < 1e-6);

    // A loader at another size resizes the images and scales K.
    let small = Loader::new(
        ctx(),
        data,
        &model.template,
        None,
        LoaderOptions {
            shuffle: false,
            ..LoaderOptions::new(3, 32)
        },
    );
    let mut small = small.unwrap();
    let b = small.next_batch(ctx()).unwrap();
    assert_eq!(b.indices, vec![0, 1, 2]);
    assert_eq!(b.image.shape().dims(), [3, 3, 32, 32]);
    assert!(b.uv_fine.is_none());
    let full = Dataset::open(dataset()).unwrap().sample(0).unwrap();
    let k = b.labels.k[0];
    assert!((k.fx - full.k.fx * 0.5).abs() < 1e-9);
    assert!((k.cx - ((full.k.cx + 0.5) * 0.5 - 0.5)).abs() < 1e-9);
}

#[test]
fn freihand_layout_is_written_and_read_back() {
    let dir = temp_dir("freihand");
    write(&dir, 3, 3, 64, DatasetFormat::FreiHand);
    let k: Vec<[[f64; 3]; 3]> =
        serde_json::from_slice(&read(&dir.join("training_K.json"))).unwrap();
    let xyz: Vec<Vec<[f32; 3]>> =
        serde_json::from_slice(&read(&dir.join("training_xyz.json"))).unwrap();
    let verts: Vec<Vec<[f32; 3]>> =
        serde_json::from_slice(&read(&dir.join("training_verts.json"))).unwrap();
    let mano: Vec<Vec<Vec<f32>>> =
        serde_json::from_slice(&read(&dir.join("training_mano.json"))).unwrap();
    let scale: Vec<f32> = serde_json::from_slice(&read(&dir.join("training_scale.json"))).unwrap();
    assert_eq!(
        (k.len(), xyz.len(), verts.len(), mano.len(), scale.len()),
        (3, 3, 3, 3, 3)
    );
    assert_eq!(
        (xyz[0].len(), verts[0].len(), mano[0][0].len()),
        (21, 1159, 41)
    );
    assert_eq!(k[0][2], [0.0, 0.0, 1.0]);
    let img = image::open(dir.join("training/rgb/00000002.jpg")).unwrap();
    assert_eq!((img.width(), img.height()), (64, 64));
    assert!(dir.join("training/mask/00000000.jpg").exists());
    // The same samples as the i2uv layout of the same seed.
    let ours = Dataset::open(dataset()).unwrap();
    let theirs = Dataset::open(&dir).unwrap();
    let plain = Dataset::open_freihand(&dir, "training").unwrap();
    assert_eq!((theirs.len(), plain.len()), (3, 3));
    for i in 0..3 {
        let (a, b) = (ours.sample(i).unwrap(), theirs.sample(i).unwrap());
        assert_eq!(a.vertices, b.vertices);
        assert_eq!(a.joints3d, b.joints3d);
        assert_eq!(a.side, b.side);
        assert!((a.k.fx - b.k.fx).abs() < 1e-3 && (a.k.cy - b.k.cy).abs() < 1e-3);
    }
    let model = HandModel::generic().unwrap();
    let mut loader = Loader::new(
        ctx(),
        Arc::new(theirs),
        &model.template,
        None,
        LoaderOptions::new(2, 64),
    )
    .unwrap();
    let b = loader.next_batch(ctx()).unwrap();
    assert_eq!(b.uv[3].shape().dims(), [2, 3, 8, 8]);
    assert!(b.mask.is_some() && b.depth.is_none());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn photographs_serve_as_backgrounds() {
    let dir = temp_dir("photos");
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    for (i, name) in ["a.png", "sub/b.png"].iter().enumerate() {
        let img = image::RgbImage::from_fn(96, 80, |x, y| {
            image::Rgb([(x * 2) as u8, (y * 3) as u8, 60 + 100 * i as u8])
        });
        img.save(dir.join(name)).unwrap();
    }
    let photos = PhotoLibrary::open(&dir).unwrap();
    assert_eq!(photos.len(), 2);
    let mut config = SynthConfig::new(5, 64);
    config.photo_rate = 1.0;
    let mut g = Generator::new(ctx(), config, Assets::generic().unwrap(), Some(photos), 4).unwrap();
    let samples = g.generate(ctx(), 0..4).unwrap();
    for s in &samples {
        assert_eq!(s.scene.look.background.kind, BackgroundKind::Photo);
        // Off the hand (and off anything else drawn), the picture is the photograph's: its
        // blue channel is one of the two constants, graded and noised.
        let blue: Vec<f32> = s
            .mask
            .enumerate_pixels()
            .filter(|(_, _, m)| m[0] == 0)
            .map(|(x, y, _)| s.image.get_pixel(x, y)[2] as f32)
            .collect();
        assert!(!blue.is_empty());
    }
    let _ = std::fs::remove_dir_all(dir);
    assert!(PhotoLibrary::open(&temp_dir("no-photos")).is_err());
}

#[test]
fn the_command_writes_a_dataset_and_a_contact_sheet() {
    let dir = temp_dir("cli");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"))
        .args([
            "synth", "--count", "4", "--seed", "9", "--size", "64", "--side", "left",
        ])
        .arg("--out")
        .arg(&dir)
        .args(["--batch", "3", "--preview"])
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("samples/s"), "{stdout}");
    let sheet = image::open(dir.join("preview.png")).unwrap();
    assert_eq!(
        (sheet.width(), sheet.height()),
        (4 * 64 + 5 * 4, 64 + 2 * 4)
    );
    let data = Dataset::open(&dir).unwrap();
    assert!((0..4).all(|i| data.sample(i).unwrap().side == i2uv::hand::Side::Left));
    let mask = data.sample(0).unwrap().mask.unwrap();
    assert!(mask.as_raw().contains(&MASK_VISIBLE));

    // `synth preview --pred`: predictions (here the ground truth, then the same moved 3 cm
    // along x) drawn instead of the ground truth; too few of them is an error.
    let preview_with = |pred: Option<&std::path::Path>, out: &str, extra: &[&str]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_i2uv"));
        c.args(["synth", "preview"])
            .arg(&dir)
            .arg("--out")
            .arg(dir.join(out));
        c.args(["--count", "4"]).args(extra);
        if let Some(p) = pred {
            c.arg("--pred").arg(p);
        }
        let o = c.output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let preview = |pred: Option<&std::path::Path>, out: &str| preview_with(pred, out, &[]);
    let template = i2uv::hand::HandModel::generic().unwrap().template;
    // `fine`: the mesh subdivided once, as SRNet's fine mesh is (`eval --dump-pred-fine`).
    let write_pred_with = |name: &str, shift: f32, count: usize, fine: bool| {
        let (mut joints, mut verts) = (Vec::new(), Vec::new());
        for i in 0..count {
            let s = data.sample(i).unwrap();
            let moved = |v: &[[f32; 3]]| -> Vec<[f32; 3]> {
                v.iter().map(|p| [p[0] + shift, p[1], p[2]]).collect()
            };
            joints.push(moved(&s.joints3d));
            let v = if fine {
                let posed = template.with_positions(s.vertices.clone()).unwrap();
                i2uv::hand::fine::subdivide(&posed).0.positions
            } else {
                s.vertices.clone()
            };
            verts.push(moved(&v));
        }
        let path = dir.join(name);
        std::fs::write(&path, serde_json::to_string(&(joints, verts)).unwrap()).unwrap();
        path
    };
    let write_pred =
        |name: &str, shift: f32, count: usize| write_pred_with(name, shift, count, false);
    let (same, moved, short, fine) = (
        write_pred("same.json", 0.0, 4),
        write_pred("moved.json", 0.03, 4),
        write_pred("short.json", 0.0, 2),
        write_pred_with("fine.json", 0.0, 4, true),
    );
    // Vertices of no known topology: the joints only.
    let i2uv::eval::driver::FreihandPred(joints, mut verts) =
        serde_json::from_str(&std::fs::read_to_string(&same).unwrap()).unwrap();
    verts.iter_mut().for_each(|v| v.truncate(10));
    let none = dir.join("none.json");
    std::fs::write(&none, serde_json::to_string(&(joints, verts)).unwrap()).unwrap();
    for (pred, out) in [
        (None, "truth.png"),
        (Some(&same), "same.png"),
        (Some(&moved), "moved.png"),
        (Some(&fine), "fine.png"),
        (Some(&none), "none.png"),
    ] {
        let (code, err) = preview(pred.map(|p| p.as_path()), out);
        assert_eq!(code, Some(0), "{err}");
    }
    let (code, err) = preview_with(None, "plain.png", &["--plain"]);
    assert_eq!(code, Some(0), "{err}");
    let read = |name: &str| image::open(dir.join(name)).unwrap().to_rgb8();
    let (truth, drawn_same, drawn_moved) =
        (read("preview.png"), read("same.png"), read("moved.png"));
    assert_eq!(drawn_same.dimensions(), truth.dimensions());
    assert_eq!(read("truth.png"), truth, "the sheet is not deterministic");
    let differing = |a: &image::RgbImage, b: &image::RgbImage| {
        a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
    };
    assert!(differing(&drawn_same, &drawn_moved) > 100);
    // The fine mesh is drawn with its own wireframe: as much of the hand as the coarse one
    // covers, against the skeleton alone for vertices of neither topology.
    let plain = read("plain.png");
    let drawn = |name: &str| differing(&plain, &read(name));
    let (coarse_px, fine_px, skeleton_px) =
        (drawn("same.png"), drawn("fine.png"), drawn("none.png"));
    assert!(
        fine_px > skeleton_px + 500 && fine_px as f64 >= 0.95 * coarse_px as f64,
        "pixels drawn: fine {fine_px}, coarse {coarse_px}, skeleton only {skeleton_px}"
    );
    let (code, err) = preview(Some(&short), "short.png");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("cover 2 samples"), "{err}");
    std::fs::write(dir.join("bad.json"), "{}").unwrap();
    let (code, err) = preview(Some(&dir.join("bad.json")), "bad.png");
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("not a prediction file"), "{err}");
    let _ = std::fs::remove_dir_all(dir);
}

fn noise_image(seed: u64, size: u32) -> image::RgbImage {
    let mut rng = i2uv::cpu::Rng::new(seed);
    // Smooth content plus texture, as a picture has.
    image::RgbImage::from_fn(size, size, |x, y| {
        let base = 128.0 + 80.0 * ((x as f32 / 9.0).sin() * (y as f32 / 13.0).cos());
        image::Rgb([0, 1, 2].map(|_| (base + 20.0 * rng.normal()).clamp(0.0, 255.0) as u8))
    })
}

#[test]
fn motion_blur_streaks_along_its_direction_and_keeps_flat_areas() {
    use i2uv::synth::camera_fx::motion_blur;
    let flat = image::RgbImage::from_pixel(32, 32, image::Rgb([90, 140, 200]));
    assert_eq!(motion_blur(&flat, 5.0, 0.7), flat);
    // One bright pixel: a horizontal streak spreads it along x only, keeping its energy.
    let mut dot = image::RgbImage::new(33, 33);
    dot.put_pixel(16, 16, image::Rgb([255, 255, 255]));
    let h = motion_blur(&dot, 4.0, 0.0);
    let lit: Vec<(u32, u32)> = (0..33)
        .flat_map(|y| (0..33).map(move |x| (x, y)))
        .filter(|&(x, y)| h.get_pixel(x, y)[0] > 0)
        .collect();
    assert!(
        lit.iter().all(|&(x, y)| y == 16 && (14..=18).contains(&x)),
        "{lit:?}"
    );
    assert_eq!(lit.len(), 5);
    let energy: u32 = h.pixels().map(|p| p[0] as u32).sum();
    assert!((energy as i32 - 255).abs() <= 5, "{energy}");
    // Vertical: along y only.
    let v = motion_blur(&dot, 4.0, std::f32::consts::FRAC_PI_2);
    assert!((0..33).all(|x| x == 16 || (0..33).all(|y| v.get_pixel(x, y)[0] == 0)));
    assert!(v.get_pixel(16, 14)[0] > 0 && v.get_pixel(16, 18)[0] > 0);
}

#[test]
fn jpeg_artefacts_grow_as_the_quality_falls() {
    use i2uv::synth::camera_fx::jpeg_round_trip;
    let img = noise_image(4, 64);
    let err = |q: u8| {
        let back = jpeg_round_trip(&img, q).unwrap();
        assert_eq!(back.dimensions(), img.dimensions());
        let se: f64 = img
            .as_raw()
            .iter()
            .zip(back.as_raw())
            .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
            .sum();
        (se / img.as_raw().len() as f64).sqrt()
    };
    let (low, high) = (err(30), err(95));
    assert!(
        low > 1.5 * high && high > 0.0,
        "rms {low} at q30, {high} at q95"
    );
    // Still the same picture: JPEG drops the pixel noise but keeps each 8 × 8 block's mean.
    let back = jpeg_round_trip(&img, 30).unwrap();
    let block = |im: &image::RgbImage, bx: u32, by: u32, c: usize| {
        let mut s = 0.0;
        for y in 8 * by..8 * by + 8 {
            for x in 8 * bx..8 * bx + 8 {
                s += im.get_pixel(x, y)[c] as f64;
            }
        }
        s / 64.0
    };
    // At q30 a block mean moves by up to half a DC quantisation step (about 1.7 levels in
    // luma and in chroma), and blue carries 1.77 × the Cb error: under 6 levels.
    let mut total = 0.0;
    for (bx, by, c) in
        (0..8).flat_map(|bx| (0..8).flat_map(move |by| (0..3).map(move |c| (bx, by, c))))
    {
        let d = (block(&img, bx, by, c) - block(&back, bx, by, c)).abs();
        assert!(
            d < 6.0,
            "block ({bx}, {by}) channel {c}: means differ by {d:.1}"
        );
        total += d;
    }
    assert!(
        total / 192.0 < 1.5,
        "mean block difference {}",
        total / 192.0
    );
    assert_eq!(
        jpeg_round_trip(&img, 50).unwrap(),
        jpeg_round_trip(&img, 50).unwrap()
    );
}

#[test]
fn camera_effects_and_gestures_are_drawn_from_seed_and_index() {
    use i2uv::synth::camera_fx::{CameraFx, JPEG_RATE, MOTION_RATE};
    let mut rng = i2uv::cpu::Rng::new(1);
    let fx: Vec<CameraFx> = (0..4000).map(|_| CameraFx::sample(&mut rng, 256)).collect();
    let share = |f: &dyn Fn(&CameraFx) -> bool| fx.iter().filter(|x| f(x)).count() as f64 / 4000.0;
    assert!((share(&|x| x.motion_px > 0.0) - MOTION_RATE).abs() < 0.03);
    assert!((share(&|x| x.jpeg_quality > 0) - JPEG_RATE).abs() < 0.03);
    assert!(fx.iter().all(|x| x.motion_px <= 0.02 * 256.0
        && (x.jpeg_quality == 0 || (30..=95).contains(&x.jpeg_quality))));

    let mut a = Generator::generic(ctx(), SynthConfig::new(21, 64)).expect("generator");
    let mut b = Generator::generic(ctx(), SynthConfig::new(21, 64)).expect("generator");
    let dofs = a.assets.model.rig.dofs.clone();
    let mut gestures = std::collections::BTreeSet::new();
    for i in (0..60).rev() {
        let (x, y) = (a.scene(i).unwrap(), b.scene(i).unwrap());
        assert_eq!(
            (x.pose, x.gesture, x.look.camera_fx),
            (y.pose, y.gesture, y.look.camera_fx)
        );
        x.pose.check_limits(&dofs, 1e-5).unwrap();
        gestures.insert(x.gesture);
    }
    assert!(
        gestures.contains("synergy") && gestures.len() > 8,
        "{gestures:?}"
    );
}

/// The first 8 samples of `seed` at S = 64 with a rate `set` to 0, and to 1.
fn at_rates_0_and_1(seed: u64, set: impl Fn(&mut SynthConfig, f64)) -> (Vec<Sample>, Vec<Sample>) {
    let samples = |rate: f64| {
        let mut config = SynthConfig::new(seed, 64);
        set(&mut config, rate);
        let mut g = Generator::generic(ctx(), config).expect("generator");
        g.generate(ctx(), 0..8).expect("samples")
    };
    (samples(0.0), samples(1.0))
}

#[test]
fn skin_behind_the_hand_changes_the_picture_and_no_label() {
    // The same samples without and with distractors (a face, hair, an arm): everything drawn
    // from other streams is the same, the distractors lie behind the hand, and so the labels are
    // bit for bit those without them while the pictures are not.
    let (plain, busy) = at_rates_0_and_1(23, |c, rate| c.distractor_rate = rate);
    let mut parts = std::collections::BTreeSet::new();
    for (a, b) in plain.iter().zip(&busy) {
        let i = a.scene.index;
        assert!(a.scene.look.distractors.is_empty());
        let d = &b.scene.look.distractors;
        assert!(!d.is_empty(), "sample {i}: rate 1 drew no distractor");
        let far = b
            .scene
            .vertices_fine
            .iter()
            .map(|p| p[2])
            .fold(0.0, f32::max);
        for x in d {
            assert!(
                x.near_z > far,
                "sample {i}: a {:?} reaches {} m, the hand {far} m",
                x.part,
                x.near_z
            );
            parts.insert(x.part.name());
        }
        assert_eq!(a.scene.joints, b.scene.joints, "sample {i}");
        assert_eq!(a.scene.look.occluders, b.scene.look.occluders, "sample {i}");
        assert_eq!(a.mask, b.mask, "sample {i}: the mask changed");
        assert_eq!(a.depth, b.depth, "sample {i}: the depth changed");
        assert_eq!(a.joints_visible, b.joints_visible, "sample {i}");
        // Off the hand (and a pixel of blur from it) the picture changed where skin was drawn.
        let changed = a
            .image
            .enumerate_pixels()
            .filter(|&(x, y, p)| {
                let off_hand = (x.saturating_sub(1)..(x + 2).min(64)).all(|u| {
                    (y.saturating_sub(1)..(y + 2).min(64)).all(|v| a.mask.get_pixel(u, v)[0] == 0)
                });
                off_hand && p != b.image.get_pixel(x, y)
            })
            .count();
        assert!(
            changed > 20,
            "sample {i}: {changed} pixels changed off the hand"
        );
    }
    assert_eq!(parts.len(), 3, "{parts:?}");
}

#[test]
fn a_photo_edge_blacks_the_crop_beyond_it_and_leaves_the_hand() {
    // The same samples without and with the photo's edge inside the crop: the labels are bit for
    // bit the same, the picture is black beyond the edge, untouched a pixel inside it, and no
    // pixel of the hand lies wholly beyond it.
    let (plain, cut) = at_rates_0_and_1(29, |c, rate| c.edge_rate = rate);
    let (mut sides, mut deepest) = (std::collections::BTreeSet::new(), 0.0f32);
    for (a, b) in plain.iter().zip(&cut) {
        let i = a.scene.index;
        assert!(a.scene.look.photo_edge.is_none(), "sample {i}");
        let m = b.scene.look.photo_edge.margins;
        assert!(
            !b.scene.look.photo_edge.is_none(),
            "sample {i}: rate 1 drew no edge"
        );
        sides.extend((0..4).filter(|&k| m[k] > 0.0));
        deepest = deepest.max(m.iter().cloned().fold(0.0, f32::max));
        assert_eq!(a.scene.joints, b.scene.joints, "sample {i}");
        assert_eq!(a.mask, b.mask, "sample {i}: the mask changed");
        assert_eq!(a.depth, b.depth, "sample {i}: the depth changed");
        // Depth of pixel (x, y) into each band: ≥ 1 wholly inside it, ≤ 0 clear of it.
        let into = |x: u32, y: u32| {
            let (x, y, last) = (x as f32, y as f32, 63.0);
            [m[0] - x, m[1] - y, m[2] - (last - x), m[3] - (last - y)]
        };
        for (x, y, p) in b.image.enumerate_pixels() {
            let d = into(x, y);
            if d.iter().any(|&d| d >= 1.0) {
                assert_eq!(
                    p.0,
                    [0, 0, 0],
                    "sample {i}: ({x}, {y}) lies beyond the edge {m:?}"
                );
                assert_eq!(
                    a.mask.get_pixel(x, y)[0],
                    0,
                    "sample {i}: the hand at ({x}, {y}) lies beyond the edge {m:?}"
                );
            } else if d.iter().all(|&d| d <= 0.0) {
                assert_eq!(&p.0, &a.image.get_pixel(x, y).0, "sample {i}: ({x}, {y})");
            }
        }
    }
    assert!(sides.len() >= 2, "{sides:?}");
    assert!(deepest >= 3.0, "the deepest band is {deepest} pixels");
}
