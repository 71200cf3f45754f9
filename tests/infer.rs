//! The reconstructor: GPU pre-processing against its CPU reference, left-hand mirroring, camera
//! outputs, template checks, exports (GLB parsed back with the gltf crate), the One-Euro filter,
//! and the `infer` command's errors.

mod common;

use std::process::Command;

use i2uv::hand::{CropBox, Intrinsics, Side};
use i2uv::infer::export::{glb_bytes, GlbMesh};
use i2uv::infer::filter::{OneEuro, OneEuroParams};
use i2uv::infer::preprocess::{self, crop_for, preprocess_ref, HandBox};
use i2uv::infer::{Camera, Frame, HandReconstructor};
use i2uv::model::Weights;
use i2uv::{Recorder, Shape, Tensor};
use image::{Rgba, RgbaImage};

fn photo(w: u32, h: u32, seed: u32) -> RgbaImage {
    RgbaImage::from_fn(w, h, |x, y| {
        let v = x
            .wrapping_mul(7)
            .wrapping_add(y.wrapping_mul(13))
            .wrapping_add(seed);
        Rgba([
            (v % 251) as u8,
            ((x * 3 + y) % 256) as u8,
            ((y * 5) % 256) as u8,
            255,
        ])
    })
}

#[test]
fn gpu_preprocess_matches_cpu_reference() {
    let ctx = common::ctx();
    let img = photo(53, 41, 3);
    let s = 32;
    let packed = preprocess::pack_rgba(&img);
    let image = Tensor::from_data(ctx, Shape::flat(packed.len()), &packed, "img").unwrap();
    let out = Tensor::filled(ctx, Shape::new(2, 3, s, s), f32::NAN, "out").unwrap();
    // a crop partly outside the image, and a mirrored one
    let crops = [
        CropBox {
            x0: -7.5,
            y0: 3.25,
            size: 49.0,
        },
        CropBox {
            x0: 10.0,
            y0: -2.0,
            size: 30.0,
        },
    ];
    let mut rec = Recorder::new(ctx);
    for (i, c) in crops.iter().enumerate() {
        preprocess::record_preprocess(&mut rec, &image, 53, 41, c, i == 1, i, &out).unwrap();
    }
    rec.run().unwrap();
    let got = out.download(ctx).unwrap();
    for (i, c) in crops.iter().enumerate() {
        let want = preprocess_ref(&img, c, i == 1, s);
        let g = &got[i * 3 * s * s..(i + 1) * 3 * s * s];
        for (k, (a, b)) in g.iter().zip(&want).enumerate() {
            assert!(
                (a - b).abs() < 2e-4,
                "item {i} value {k}: gpu {a} vs cpu {b}"
            );
        }
    }
}

#[test]
fn crops_and_boxes() {
    let b: HandBox = "10,20,30,60".parse().unwrap();
    let c = crop_for(200, 100, Some(b)).unwrap();
    assert_eq!(c.size, 80.0);
    assert_eq!((c.x0, c.y0), (25.0 - 40.0, 50.0 - 40.0));
    let whole = crop_for(200, 100, None).unwrap();
    assert_eq!((whole.x0, whole.y0, whole.size), (0.0, -50.0, 200.0));
    assert!(crop_for(200, 100, Some("300,10,20,20".parse().unwrap())).is_err());
    assert!(crop_for(200, 100, Some("10,10,0,20".parse().unwrap())).is_err());
    assert!("1,2,3".parse::<HandBox>().is_err());
    assert!("a,b,c,d".parse::<HandBox>().is_err());
}

#[test]
fn reconstructor_mirrors_left_hands_and_places_them_in_the_camera() {
    let ctx = common::ctx();
    let weights = Weights::init(&common::tiny_config(), 1).unwrap();
    let mut rec = HandReconstructor::builder(ctx, &weights).build().unwrap();
    let s = rec.input_size() as u32;
    let img = photo(s, s, 9);
    let mirrored = RgbaImage::from_fn(s, s, |x, y| *img.get_pixel(s - 1 - x, y));
    let crop = crop_for(s, s, None).unwrap();
    let k = Intrinsics {
        fx: 300.0,
        fy: 310.0,
        cx: 31.5,
        cy: 30.0,
    };
    let frames = [
        Frame {
            image: &img,
            crop,
            side: Side::Right,
            camera: None,
        },
        Frame {
            image: &mirrored,
            crop,
            side: Side::Left,
            camera: None,
        },
        Frame {
            image: &img,
            crop,
            side: Side::Right,
            camera: Some(Camera {
                intrinsics: k,
                root_depth: Some(0.6),
            }),
        },
    ];
    // the network input of the left frame is the right frame's input
    let input = rec.preprocess(&frames).unwrap();
    let plane = 3 * (s * s) as usize;
    assert!(input.iter().all(|v| v.is_finite()));
    assert_eq!(&input[..plane], &input[plane..2 * plane]);
    let hands = rec.reconstruct(&frames).unwrap();
    assert_eq!(hands.len(), 3);
    let kx = (s as f32 - 1.0) / s as f32;
    for (r, l) in hands[0].vertices.iter().zip(&hands[1].vertices) {
        assert!((r[0] - (kx - l[0])).abs() < 1e-5 && (r[1] - l[1]).abs() < 1e-6);
        assert!((r[2] - l[2]).abs() < 1e-6);
    }
    assert_eq!(hands[0].vertices.len(), rec.model().vertex_count());
    assert_eq!(hands[0].vertices_fine.len(), rec.fine().vertex_count());
    assert_eq!(hands[0].joints3d.len(), 21);
    // metric output: joints project onto the 2D joints with K; the wrist sits at the given depth
    let h = &hands[2];
    assert!(h.metric);
    for (j3, j2) in h.joints3d.iter().zip(&h.joints2d) {
        let u = k.fx * j3[0] as f64 / j3[2] as f64 + k.cx;
        let v = k.fy * j3[1] as f64 / j3[2] as f64 + k.cy;
        // regressing after the (non-linear) unprojection: small difference only
        assert!(
            (u - j2[0] as f64).abs() < 0.5 && (v - j2[1] as f64).abs() < 0.5,
            "{u},{v} vs {j2:?}"
        );
    }
    // the same photo again reuses the plan and gives the same answer
    let again = rec.reconstruct(&frames[..1]).unwrap();
    let once = rec.reconstruct(&frames[..1]).unwrap();
    assert_eq!(again[0].vertices, once[0].vertices);
    // pipelined: frame k+1 is submitted before frame k is read back; same answers
    let other = photo(s, s, 77);
    let f2 = Frame {
        image: &other,
        ..frames[0]
    };
    let want_b = rec.reconstruct(&[f2]).unwrap();
    let ta = rec.submit(&frames[..1]).unwrap();
    let tb = rec.submit(&[f2]).unwrap();
    assert!(
        rec.submit(&frames[..1]).is_err(),
        "a third batch of one while two are in flight"
    );
    let got_a = rec.collect(ta).unwrap();
    let got_b = rec.collect(tb).unwrap();
    assert_eq!(got_a[0].vertices, once[0].vertices);
    assert_eq!(got_b[0].vertices, want_b[0].vertices);
    assert_ne!(got_a[0].vertices, got_b[0].vertices);
    // a prior root depth when none is given
    let f = Frame {
        camera: Some(Camera {
            intrinsics: k,
            root_depth: None,
        }),
        ..frames[0]
    };
    let p = rec.reconstruct(&[f]).unwrap();
    let z = p[0].root_depth.unwrap();
    assert!(z.is_finite() && z > 0.0);
}

#[test]
fn weights_of_another_template_are_refused() {
    let ctx = common::ctx();
    let mut c = common::tiny_config();
    c.template = "other-hand:0123456789abcdef".into();
    let weights = Weights::init(&c, 1).unwrap();
    let err = HandReconstructor::builder(ctx, &weights)
        .build()
        .err()
        .expect("refused");
    assert!(err.to_string().contains("template"), "{err}");
}

#[test]
fn glb_parses_back() {
    let pos = [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let faces = [[0u32, 1, 2], [0, 2, 3]];
    let bytes = glb_bytes(&[
        GlbMesh {
            name: "a",
            positions: &pos,
            faces: &faces,
        },
        GlbMesh {
            name: "b",
            positions: &pos[..3],
            faces: &faces[..1],
        },
    ])
    .unwrap();
    assert_eq!(bytes.len() % 4, 0);
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.clone().unwrap();
    let meshes: Vec<_> = g.meshes().collect();
    assert_eq!(meshes.len(), 2);
    let prim = meshes[0].primitives().next().unwrap();
    let reader = prim.reader(|_| Some(&blob));
    let p: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(p, pos.to_vec());
    let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!(idx, vec![0, 1, 2, 0, 2, 3]);
    assert!(glb_bytes(&[GlbMesh {
        name: "bad",
        positions: &pos[..2],
        faces: &faces
    }])
    .is_err());
}

#[test]
fn one_euro_smooths_jitter_and_follows_motion() {
    let mut f = OneEuro::new(OneEuroParams::default());
    let mut dev_raw = 0.0;
    let mut dev_out = 0.0;
    for i in 0..200 {
        let t = i as f64 / 30.0;
        let noise: f64 = if i % 2 == 0 { 0.01 } else { -0.01 };
        let mut v = [(0.5 + noise) as f32];
        f.filter(t, &mut v);
        if i > 50 {
            dev_raw += noise.abs();
            dev_out += (v[0] as f64 - 0.5).abs();
        }
    }
    assert!(dev_out < 0.3 * dev_raw, "{dev_out} vs {dev_raw}");
    // a constant stays constant; a step is followed
    let mut g = OneEuro::new(OneEuroParams {
        beta: 1.0,
        ..Default::default()
    });
    let mut last = 0.0;
    for i in 0..60 {
        let mut v = [if i < 10 { 0.0 } else { 1.0 }];
        g.filter(i as f64 / 30.0, &mut v);
        last = v[0];
    }
    assert!((last - 1.0).abs() < 0.01, "{last}");
}

#[test]
fn infer_command_reports_clear_errors() {
    let exe = env!("CARGO_BIN_EXE_i2uv");
    let dir = std::env::temp_dir().join(format!("i2uv-infer-err-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("not-an-image.png");
    std::fs::write(&bad, b"hello").unwrap();
    let w = dir.join("w.safetensors");
    Weights::init(&common::tiny_config(), 0)
        .unwrap()
        .save(&w, false)
        .unwrap();
    let img = dir.join("p.png");
    photo(40, 30, 1).save(&img).unwrap();
    let run = |args: &[&str]| {
        let o = Command::new(exe).args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let ws = w.to_str().unwrap();
    let (code, err) = run(&["infer", "/nonexistent/hand.jpg", "--weights", ws]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no such file"), "{err}");
    let (code, err) = run(&["infer", bad.to_str().unwrap(), "--weights", ws]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("not-an-image.png") && !err.contains("panicked"),
        "{err}"
    );
    let out = dir.join("out");
    let (code, err) = run(&[
        "infer",
        img.to_str().unwrap(),
        "--weights",
        ws,
        "--bbox",
        "100,100,10,10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("outside"), "{err}");
    let (code, err) = run(&[
        "infer",
        img.to_str().unwrap(),
        "--weights",
        "/nonexistent/w.safetensors",
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no such file"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn infer_command_writes_every_output_for_a_folder_in_batches() {
    let exe = env!("CARGO_BIN_EXE_i2uv");
    let dir = std::env::temp_dir().join(format!("i2uv-infer-ok-{}", std::process::id()));
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let w = dir.join("w.safetensors");
    Weights::init(&common::tiny_config(), 0)
        .unwrap()
        .save(&w, false)
        .unwrap();
    photo(48, 64, 1).save(photos.join("a.png")).unwrap();
    image::DynamicImage::ImageRgba8(photo(70, 50, 2))
        .to_luma16()
        .save(photos.join("b.png"))
        .unwrap();
    let out = dir.join("out");
    let o = Command::new(exe)
        .args([
            "infer",
            photos.to_str().unwrap(),
            "--weights",
            w.to_str().unwrap(),
        ])
        .args([
            "--batch",
            "2",
            "--side",
            "left",
            "--focal",
            "60",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for stem in ["a", "b"] {
        for ext in ["coarse.obj", "fine.obj", "glb", "json", "overlay.png"] {
            let p = out.join(format!("{stem}.{ext}"));
            assert!(
                p.metadata().map(|m| m.len() > 0).unwrap_or(false),
                "{}",
                p.display()
            );
        }
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("{stem}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(j["side"], "left");
        assert_eq!(j["joints3d"].as_array().unwrap().len(), 21);
        assert_eq!(j["weights_trained"], false);
        gltf::Gltf::open(out.join(format!("{stem}.glb"))).unwrap();
    }
    let ov = image::open(out.join("b.overlay.png")).unwrap();
    assert_eq!((ov.width(), ov.height()), (70, 50));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn infer_command_reports_bad_images_and_goes_on() {
    let exe = env!("CARGO_BIN_EXE_i2uv");
    let dir = std::env::temp_dir().join(format!("i2uv-infer-mixed-{}", std::process::id()));
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let w = dir.join("w.safetensors");
    Weights::init(&common::tiny_config(), 0)
        .unwrap()
        .save(&w, false)
        .unwrap();
    photo(40, 56, 3).save(photos.join("a.png")).unwrap();
    // Random bytes behind a PNG name, and a JPEG cut off before its scan (a JPEG cut inside
    // the scan decodes, the missing blocks left grey).
    let mut state = 0x9e37_79b9u32;
    let noise: Vec<u8> = (0..3000)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 24) as u8
        })
        .collect();
    std::fs::write(photos.join("b.png"), &noise).unwrap();
    let mut jpeg = Vec::new();
    image::DynamicImage::ImageRgba8(photo(64, 48, 4))
        .to_rgb8()
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    let sos = jpeg.windows(2).position(|w| w == [0xff, 0xda]).unwrap();
    std::fs::write(photos.join("c.jpg"), &jpeg[..sos]).unwrap();
    photo(50, 50, 5).save(photos.join("d.png")).unwrap();
    let out = dir.join("out");
    let o = Command::new(exe)
        .args(["infer", photos.to_str().unwrap(), "--weights"])
        .args([
            w.to_str().unwrap(),
            "--batch",
            "2",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for bad in ["b.png", "c.jpg"] {
        let path = photos.join(bad).display().to_string();
        let line = err
            .lines()
            .find(|l| l.starts_with(&format!("{path}: ")))
            .unwrap_or_else(|| panic!("no line for {path} in: {err}"));
        assert!(line.len() > path.len() + 4, "no reason given: {line}");
    }
    assert!(
        err.contains(&format!(
            "2 of 4 images failed: {}, {}",
            photos.join("b.png").display(),
            photos.join("c.jpg").display()
        )),
        "{err}"
    );
    // The good images were reconstructed, the bad ones left nothing behind.
    for stem in ["a", "d"] {
        for ext in ["coarse.obj", "fine.obj", "glb", "json", "overlay.png"] {
            let p = out.join(format!("{stem}.{ext}"));
            assert!(p.metadata().is_ok_and(|m| m.len() > 0), "{}", p.display());
        }
    }
    let written: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(written.len(), 10, "{written:?}");
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("wrote 2 hand(s)"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG with an eXIf chunk saying "rotate 90° clockwise" (orientation 6) is read upright.
#[test]
fn exif_orientation_is_honoured() {
    let img = photo(6, 4, 5);
    let mut png = Vec::new();
    image::DynamicImage::ImageRgba8(img.clone())
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    // big-endian TIFF header, one IFD entry: Orientation (0x0112), SHORT, 1, value 6
    let exif: Vec<u8> = [
        &b"MM\0\x2a\0\0\0\x08"[..],
        &[0, 1],
        &[0x01, 0x12, 0, 3, 0, 0, 0, 1, 0, 6, 0, 0],
        &[0, 0, 0, 0],
    ]
    .concat();
    let mut chunk = (exif.len() as u32).to_be_bytes().to_vec();
    let mut body = b"eXIf".to_vec();
    body.extend_from_slice(&exif);
    chunk.extend_from_slice(&body);
    chunk.extend_from_slice(&crc32(&body).to_be_bytes());
    // insert after the IHDR chunk (8-byte signature + 25-byte IHDR)
    let mut out = png[..33].to_vec();
    out.extend_from_slice(&chunk);
    out.extend_from_slice(&png[33..]);
    let dir = std::env::temp_dir().join(format!("i2uv-exif-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("rotated.png");
    std::fs::write(&p, &out).unwrap();
    let got = preprocess::load_image(&p).unwrap();
    let want = image::imageops::rotate90(&img);
    assert_eq!((got.width(), got.height()), (4, 6));
    assert_eq!(got, want);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn infer_command_takes_hands_from_a_landmark_file() {
    use i2uv::eval::photos::{LandmarkFile, TrainingFraming};
    use i2uv::hand::HandModel;
    use i2uv::synth::assets::Assets;

    let exe = env!("CARGO_BIN_EXE_i2uv");
    let samples = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/samples/photos");
    let marks = samples.join("mediapipe_landmarks.json");
    let dir = std::env::temp_dir().join(format!("i2uv-infer-marks-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("w.safetensors");
    let config = common::tiny_config();
    Weights::init(&config, 0).unwrap().save(&w, false).unwrap();
    let ws = w.to_str().unwrap();
    let out = dir.join("out");
    let o = Command::new(exe)
        .args([
            "infer",
            "--landmarks",
            marks.to_str().unwrap(),
            "--weights",
            ws,
        ])
        .args(["--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");

    // Every hand of the file, named by its photo (and its index where a photo has several),
    // cropped as eval-photos crops it, with the file's side and box.
    let file = LandmarkFile::read(&marks).unwrap();
    let framing =
        TrainingFraming::generic(&Assets::new(HandModel::generic().unwrap()).unwrap(), 64).unwrap();
    let mut hands = 0;
    for photo in &file.images {
        let stem = photo.image.rsplit_once('.').unwrap().0;
        for (k, h) in photo.hands.iter().enumerate() {
            hands += 1;
            let name = match photo.hands.len() {
                1 => stem.to_string(),
                _ => format!("{stem}.hand{k}"),
            };
            for ext in ["coarse.obj", "fine.obj", "glb", "overlay.png"] {
                let p = out.join(format!("{name}.{ext}"));
                assert!(p.metadata().is_ok_and(|m| m.len() > 0), "{}", p.display());
            }
            let json: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join(format!("{name}.json"))).unwrap(),
            )
            .unwrap();
            assert_eq!(
                json["side"],
                serde_json::to_value(h.side).unwrap(),
                "{name}"
            );
            let b = &json["bbox"];
            let got = [&b["x"], &b["y"], &b["w"], &b["h"]].map(|v| v.as_f64().unwrap());
            for (g, w) in got.iter().zip(h.bbox) {
                assert!(
                    (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                    "{name}: {got:?} {:?}",
                    h.bbox
                );
            }
            let want = framing.crop(&h.hand_box(), h.side).unwrap();
            let c = &json["crop"];
            let crop = [&c["x0"], &c["y0"], &c["size"]].map(|v| v.as_f64().unwrap());
            // Equal up to the JSON round trip's last bit.
            for (g, w) in crop.iter().zip([want.x0, want.y0, want.size]) {
                assert!(
                    (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                    "{name}: {crop:?} {want:?}"
                );
            }
            let ov = image::open(out.join(format!("{name}.overlay.png"))).unwrap();
            assert_eq!((ov.width(), ov.height()), (photo.width, photo.height));
        }
    }
    assert!(hands >= 2 && file.images.iter().any(|p| p.hands.len() > 1));

    // Errors: the photos' folder is the only input allowed; --bbox does not mix with it; a
    // photo that is not the one the landmarks were found on is named.
    let run = |args: &[&str]| {
        let o = Command::new(exe).args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let m = marks.to_str().unwrap();
    let s = samples.to_str().unwrap();
    let (code, err) = run(&["infer", s, s, "--landmarks", m, "--weights", ws]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("at most one input"), "{err}");
    let (code, err) = run(&[
        "infer",
        "--landmarks",
        m,
        "--bbox",
        "1,1,5,5",
        "--weights",
        ws,
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--bbox"), "{err}");
    let other = dir.join("photos");
    std::fs::create_dir_all(&other).unwrap();
    for p in &file.images {
        // The right names, the wrong sizes.
        image::DynamicImage::ImageRgba8(photo(p.width + 1, p.height, 1))
            .to_rgb8()
            .save(other.join(&p.image))
            .unwrap();
    }
    let o2 = out.join("x");
    let args = [
        "infer",
        other.to_str().unwrap(),
        "--landmarks",
        m,
        "--weights",
        ws,
    ];
    let (code, err) = run(&[&args[..], &["--out", o2.to_str().unwrap()]].concat());
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("but the landmarks were found on") && !err.contains("panicked"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
