//! Bad input, nothing lost: a few hundred corrupted variants each of a weights file, a PNG, a
//! JPEG, an OBJ template and a dataset label shard go to their loaders. Truncated at many
//! lengths, bit-flipped at seeded random positions, and with absurd header lengths, shapes,
//! offsets, dtypes and image dimensions. Every load must return (no panic, no absurd
//! allocation), and every error must name the file.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use i2uv::cpu::Rng;
use i2uv::data::format::{
    depth_file, image_file, mask_file, shard_file, Meta, ShardMeta, SideChoice, TemplateMeta,
    DEPTH_UNIT, FORMAT_I2UV, MASK_HIDDEN, MASK_VISIBLE, META_FILE,
};
use i2uv::data::shards::ShardBuilder;
use i2uv::data::Dataset;
use i2uv::hand::TemplateMesh;
use i2uv::infer::preprocess::load_image;
use i2uv::model::Weights;

struct Variant {
    what: String,
    bytes: Vec<u8>,
}

fn variant(what: impl Into<String>, bytes: Vec<u8>) -> Variant {
    Variant {
        what: what.into(),
        bytes,
    }
}

/// Truncations at every length up to 64 bytes and at 60 more spread over the file, then 160
/// variants with 1 to 3 flipped bits, two thirds of them in the first `header` bytes where the
/// structure lives.
fn generic_variants(base: &[u8], header: usize, seed: u64) -> Vec<Variant> {
    let mut out = Vec::new();
    let n = base.len();
    let mut cuts: Vec<usize> = (0..n.min(65)).collect();
    cuts.extend((1..=60).map(|k| k * n / 61));
    cuts.push(n - 1);
    cuts.sort_unstable();
    cuts.dedup();
    for cut in cuts {
        out.push(variant(
            format!("truncated to {cut} of {n} bytes"),
            base[..cut].to_vec(),
        ));
    }
    let mut rng = Rng::new(seed);
    for k in 0..160 {
        let mut bytes = base.to_vec();
        let mut at = Vec::new();
        for _ in 0..1 + rng.next_u64() % 3 {
            let span = if k % 3 == 2 { n } else { header.min(n) };
            let pos = (rng.next_u64() % span as u64) as usize;
            let bit = rng.next_u64() % 8;
            bytes[pos] ^= 1 << bit;
            at.push(format!("{pos}:{bit}"));
        }
        out.push(variant(format!("bits flipped at {}", at.join(", ")), bytes));
    }
    out
}

/// A safetensors file with its JSON header replaced by `json` (the length prefix fixed up).
fn with_header(base: &[u8], json: &str) -> Vec<u8> {
    let n = u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(json.as_bytes());
    out.extend_from_slice(&base[8 + n..]);
    out
}

/// Replaces the contents of the `k`-th `"key":[...]` array of `json`.
fn replace_array(json: &str, key: &str, k: usize, with: &str) -> Option<String> {
    let pattern = format!("\"{key}\":[");
    let start = json.match_indices(&pattern).nth(k)?.0 + pattern.len();
    let end = start + json[start..].find(']')?;
    Some(format!("{}{with}{}", &json[..start], &json[end..]))
}

/// Absurd header lengths, shapes, data offsets, dtypes and metadata values.
fn safetensors_variants(base: &[u8]) -> Vec<Variant> {
    let mut out = Vec::new();
    let n = u64::from_le_bytes(base[..8].try_into().unwrap());
    let len = base.len() as u64;
    for bad in [
        0,
        1,
        7,
        n - 1,
        n + 1,
        len - 8,
        len - 7,
        len,
        1 << 32,
        100_000_001,
        u64::MAX / 2,
        u64::MAX - 7,
        u64::MAX,
    ] {
        let mut b = base.to_vec();
        b[..8].copy_from_slice(&bad.to_le_bytes());
        out.push(variant(format!("header length {bad}"), b));
    }
    let json = std::str::from_utf8(&base[8..8 + n as usize])
        .unwrap()
        .trim_end();
    let tensors = json.matches("\"shape\":[").count();
    for k in (0..tensors).step_by((tensors / 6).max(1)) {
        for shape in [
            "18446744073709551615",
            "4294967296,4294967296",
            "4611686018427387904,4",
            "0",
            "",
            "1,1,1,1,1,1,1,1,1,1,1,1,1,1,1,1,1,1,1,1",
            "3,1000000000000",
        ] {
            if let Some(j) = replace_array(json, "shape", k, shape) {
                out.push(variant(
                    format!("tensor {k}: shape [{shape}]"),
                    with_header(base, &j),
                ));
            }
        }
        for offsets in [
            "0,18446744073709551615",
            "18446744073709551615,0",
            "18446744073709551608,18446744073709551615",
            "9,3",
            "0,1",
            "0",
        ] {
            if let Some(j) = replace_array(json, "data_offsets", k, offsets) {
                out.push(variant(
                    format!("tensor {k}: data_offsets [{offsets}]"),
                    with_header(base, &j),
                ));
            }
        }
    }
    for (from, to) in [
        ("\"F32\"", "\"F64\""),
        ("\"F32\"", "\"U8\""),
        ("\"F32\"", "\"BOOL\""),
        ("\"F32\"", "\"F8_E4M3\""),
        ("\"F32\"", "\"Q4\""),
        ("\"I32\"", "\"U8\""),
        ("\"I32\"", "\"I16\""),
        ("\"I64\"", "\"U8\""),
    ] {
        if json.contains(from) {
            out.push(variant(
                format!("first dtype {from} → {to}"),
                with_header(base, &json.replacen(from, to, 1)),
            ));
        }
    }
    // Metadata values that are numbers, made absurd.
    let mut numbers = Vec::new();
    let mut rest = json;
    let mut offset = 0;
    while let Some(i) = rest.find(":\"") {
        let start = offset + i + 2;
        let Some(end) = json[start..].find('"').map(|e| start + e) else {
            break;
        };
        if end > start && json[start..end].bytes().all(|c| c.is_ascii_digit()) {
            numbers.push((start, end));
        }
        offset = end;
        rest = &json[end..];
    }
    for (start, end) in numbers.into_iter().take(12) {
        for value in ["18446744073709551615", "4294967296", "0", "-1", "1e30"] {
            let j = format!("{}{value}{}", &json[..start], &json[end..]);
            out.push(variant(
                format!("metadata value at {start} → {value}"),
                with_header(base, &j),
            ));
        }
    }
    out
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

/// The PNG chunks: (offset of the length field, data length).
fn png_chunks(png: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 12 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
        out.push((at, len));
        at += 12 + len;
    }
    out
}

/// IHDR with absurd dimensions, depths and colour types (CRC fixed, so the decoder believes
/// them), and every chunk's length field made absurd.
fn png_variants(base: &[u8]) -> Vec<Variant> {
    let mut out = Vec::new();
    let ihdr = 8;
    let patch_ihdr = |edit: &dyn Fn(&mut [u8])| {
        let mut b = base.to_vec();
        edit(&mut b[ihdr + 8..ihdr + 8 + 13]);
        let crc = crc32(&b[ihdr + 4..ihdr + 8 + 13]);
        b[ihdr + 21..ihdr + 25].copy_from_slice(&crc.to_be_bytes());
        b
    };
    for (w, h) in [
        (0u32, 16u32),
        (16, 0),
        (0x7fff_ffff, 0x7fff_ffff),
        (0xffff_ffff, 1),
        (1, 0xffff_ffff),
        (1 << 16, 1 << 16),
        (1 << 20, 1 << 12),
        (17, 16),
        (16, 4096),
    ] {
        out.push(variant(
            format!("IHDR {w}×{h}"),
            patch_ihdr(&|d: &mut [u8]| {
                d[..4].copy_from_slice(&w.to_be_bytes());
                d[4..8].copy_from_slice(&h.to_be_bytes());
            }),
        ));
    }
    for (depth, colour) in [
        (16u8, 6u8),
        (3, 2),
        (0, 6),
        (255, 6),
        (8, 7),
        (8, 3),
        (1, 0),
    ] {
        out.push(variant(
            format!("IHDR depth {depth}, colour type {colour}"),
            patch_ihdr(&|d: &mut [u8]| {
                d[8] = depth;
                d[9] = colour;
            }),
        ));
    }
    for (k, (at, len)) in png_chunks(base).into_iter().enumerate() {
        for bad in [0u32, 1, len as u32 + 1, 0x7fff_ffff, 0xffff_ffff] {
            let mut b = base.to_vec();
            b[at..at + 4].copy_from_slice(&bad.to_be_bytes());
            out.push(variant(format!("chunk {k}: length {bad}"), b));
        }
    }
    out
}

/// SOF dimensions and component counts made absurd, and every marker segment's length.
fn jpeg_variants(base: &[u8]) -> Vec<Variant> {
    let mut out = Vec::new();
    let mut segments = Vec::new();
    let mut at = 2;
    while at + 4 <= base.len() && base[at] == 0xff {
        let marker = base[at + 1];
        let len = u16::from_be_bytes([base[at + 2], base[at + 3]]) as usize;
        segments.push((at, marker));
        if marker == 0xda {
            break;
        }
        at += 2 + len;
    }
    for &(at, marker) in &segments {
        if marker == 0xc0 {
            for (h, w) in [
                (0u16, 32u16),
                (32, 0),
                (0xffff, 0xffff),
                (1, 0xffff),
                (33, 32),
            ] {
                let mut b = base.to_vec();
                b[at + 5..at + 7].copy_from_slice(&h.to_be_bytes());
                b[at + 7..at + 9].copy_from_slice(&w.to_be_bytes());
                out.push(variant(format!("SOF {w}×{h}"), b));
            }
            for comps in [0u8, 2, 4, 255] {
                let mut b = base.to_vec();
                b[at + 9] = comps;
                out.push(variant(format!("SOF {comps} components"), b));
            }
        }
        for bad in [0u16, 1, 2, 0xffff] {
            let mut b = base.to_vec();
            b[at + 2..at + 4].copy_from_slice(&bad.to_be_bytes());
            out.push(variant(
                format!("marker {marker:#04x} at {at}: length {bad}"),
                b,
            ));
        }
    }
    out
}

/// Face and vertex lines replaced by absurd ones.
fn obj_variants(base: &str) -> Vec<Variant> {
    let mut out = Vec::new();
    let lines: Vec<&str> = base.lines().collect();
    let first_face = lines.iter().position(|l| l.starts_with("f ")).unwrap();
    let first_vertex = lines.iter().position(|l| l.starts_with("v ")).unwrap();
    let first_uv = lines.iter().position(|l| l.starts_with("vt ")).unwrap();
    let replace = |at: usize, with: &str| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[at] = with.to_string();
        l.join("\n")
    };
    let long_face = format!("f {}", vec!["1/1"; 5000].join(" "));
    let long_word = format!("v {} 0 0", "9".repeat(100_000));
    for face in [
        "f 4294967297/1 2/2 3/3",
        "f 18446744073709551616/1 2/2 3/3",
        "f 0/0 1/1 2/2",
        "f -99999999999/1 1/1 1/1",
        "f -1/-1 -1/-1 -1/-1",
        "f 1/1 1/1",
        "f 1//1 2//2 3//3",
        "f 1/99999999 2/2 3/3",
        "f",
        "f ///",
        "f 1/1/1/1/1 2/2 3/3",
        long_face.as_str(),
    ] {
        out.push(variant(
            format!("face line '{:.40}'", face),
            replace(first_face, face).into_bytes(),
        ));
    }
    for v in [
        "v 1e999 nan inf",
        "v nan nan nan",
        "v",
        "v 1",
        "v 1 2 3 4 5 6 7 8 9",
        "v 0x10 0 0",
        long_word.as_str(),
    ] {
        out.push(variant(
            format!("vertex line '{:.40}'", v),
            replace(first_vertex, v).into_bytes(),
        ));
    }
    for t in ["vt nan nan", "vt 1e999 -1e999", "vt", "vt 0.5"] {
        out.push(variant(
            format!("uv line '{t}'"),
            replace(first_uv, t).into_bytes(),
        ));
    }
    let no_uvs: Vec<&str> = lines
        .iter()
        .copied()
        .filter(|l| !l.starts_with("vt "))
        .collect();
    out.push(variant(
        "every vt line removed",
        no_uvs.join("\n").into_bytes(),
    ));
    let continued: Vec<String> = lines.iter().map(|l| format!("{l} \\")).collect();
    out.push(variant(
        "every line continued",
        continued.join("\n").into_bytes(),
    ));
    out
}

/// Writes each variant to `path`, loads it, and collects what went wrong: a panic, or an error
/// that does not name the file. Returns (loaded, refused).
fn check_loader(
    path: &Path,
    variants: &[Variant],
    load: &dyn Fn(&Path) -> Result<(), String>,
) -> (usize, usize) {
    let name = path.display().to_string();
    let mut problems = Vec::new();
    let (mut ok, mut err) = (0, 0);
    for v in variants {
        std::fs::write(path, &v.bytes).unwrap();
        match catch_unwind(AssertUnwindSafe(|| load(path))) {
            Ok(Ok(())) => ok += 1,
            Ok(Err(message)) => {
                err += 1;
                if !message.contains(&name) {
                    problems.push(format!(
                        "{}: the error does not name the file: {message}",
                        v.what
                    ));
                }
            }
            Err(panic) => {
                let message = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                problems.push(format!("{}: panicked: {message}", v.what));
            }
        }
    }
    assert!(
        problems.is_empty(),
        "{} of {} variants of {name} went wrong:\n{}",
        problems.len(),
        variants.len(),
        problems.join("\n")
    );
    (ok, err)
}

/// The variants must include real refusals, and the unchanged file must load.
fn assert_mixed(what: &str, counts: (usize, usize), total: usize) {
    assert!(total >= 200, "{what}: only {total} variants");
    assert!(
        counts.1 >= total / 3,
        "{what}: only {} of {total} refused",
        counts.1
    );
}

#[test]
fn corrupted_weights_files_are_refused_cleanly() {
    let dir = common::temp_dir("corrupt-weights");
    let good = dir.join("good.safetensors");
    Weights::init(&common::tiny_config(), 3)
        .unwrap()
        .save(&good, false)
        .unwrap();
    let base = std::fs::read(&good).unwrap();
    Weights::load(&good).unwrap();
    let header = 8 + u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let mut variants = generic_variants(&base, header, 1);
    variants.extend(safetensors_variants(&base));
    let load = |p: &Path| Weights::load(p).map(drop).map_err(|e| e.to_string());
    let counts = check_loader(&dir.join("weights.safetensors"), &variants, &load);
    assert_mixed("weights", counts, variants.len());
    common::remove_temp_dir(&dir);
}

fn test_image(w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 7 + y) as u8, (y * 11) as u8, (x * y) as u8])
    })
}

#[test]
fn corrupted_images_are_refused_cleanly() {
    let dir = common::temp_dir("corrupt-images");
    let load = |p: &Path| load_image(p).map(drop).map_err(|e| e.to_string());
    for format in [image::ImageFormat::Png, image::ImageFormat::Jpeg] {
        let mut base = Vec::new();
        image::DynamicImage::ImageRgb8(test_image(32, 24))
            .write_to(&mut std::io::Cursor::new(&mut base), format)
            .unwrap();
        let (ext, header) = match format {
            image::ImageFormat::Png => ("png", 64),
            _ => ("jpg", 700),
        };
        let path = dir.join(format!("photo.{ext}"));
        std::fs::write(&path, &base).unwrap();
        load(&path).unwrap();
        let mut variants = generic_variants(&base, header, 2);
        variants.extend(match format {
            image::ImageFormat::Png => png_variants(&base),
            _ => jpeg_variants(&base),
        });
        let counts = check_loader(&path, &variants, &load);
        assert_mixed(ext, counts, variants.len());
    }
    common::remove_temp_dir(&dir);
}

#[test]
fn corrupted_templates_are_refused_cleanly() {
    let dir = common::temp_dir("corrupt-obj");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/hand/generic-hand.obj"
    ))
    .unwrap();
    let path = dir.join("hand.obj");
    let load = |p: &Path| {
        TemplateMesh::read_obj(p)
            .map(drop)
            .map_err(|e| e.to_string())
    };
    std::fs::write(&path, &text).unwrap();
    load(&path).unwrap();
    let header = text.find("\nf ").unwrap() + 200;
    let mut variants = generic_variants(text.as_bytes(), header, 3);
    variants.extend(obj_variants(&text));
    let counts = check_loader(&path, &variants, &load);
    assert_mixed("obj", counts, variants.len());
    common::remove_temp_dir(&dir);
}

const SAMPLES: usize = 3;
const SIZE: u32 = 16;

/// Which shard rows [`shard_bytes`] makes wrong on purpose.
#[derive(Clone, Copy, PartialEq)]
enum Flaw {
    None,
    SideAsU8,
    SideCode(i32),
    Joints(usize),
    VertexPairs,
}

/// A label shard of [`SAMPLES`] samples in the writer's format, random values.
fn shard_bytes(dir: &Path, flaw: Flaw, seed: u64) -> Vec<u8> {
    use safetensors::Dtype;
    let mut rng = Rng::new(seed);
    let mut b = ShardBuilder::new(0);
    for i in 0..SAMPLES {
        b.push("index", Dtype::I64, &[], &(i as i64).to_le_bytes());
        match flaw {
            Flaw::SideAsU8 => b.push("side", Dtype::U8, &[], &[1]),
            Flaw::SideCode(c) => b.push("side", Dtype::I32, &[], &c.to_le_bytes()),
            _ => b.push("side", Dtype::I32, &[], &((i % 2) as i32).to_le_bytes()),
        }
        let f = SIZE as f32;
        let k = [f, 0.0, f / 2.0, 0.0, f, f / 2.0, 0.0, 0.0, 1.0];
        b.f32s("K", &[3, 3], k.into_iter());
        let joints = if let Flaw::Joints(j) = flaw { j } else { 21 };
        let mut values = |n: usize| (0..n).map(|_| rng.uniform(-0.1, 0.1)).collect::<Vec<_>>();
        b.f32s("joints3d", &[joints, 3], values(3 * joints).into_iter());
        if flaw == Flaw::VertexPairs {
            b.f32s("vertices", &[8, 2], values(16).into_iter());
        } else {
            b.f32s("vertices", &[8, 3], values(24).into_iter());
        }
        b.f32s("vertices_fine", &[12, 3], values(36).into_iter());
        b.end_row();
    }
    let path = dir.join("shard.tmp");
    b.write(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    bytes
}

/// An i2uv dataset of [`SAMPLES`] samples at S = [`SIZE`], whose one label shard the test
/// then replaces.
fn write_dataset_dir(dir: &Path) {
    for sub in ["images", "masks", "depth", "labels"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    for i in 0..SAMPLES {
        test_image(SIZE, SIZE)
            .save(dir.join(image_file(i)))
            .unwrap();
        image::GrayImage::from_fn(SIZE, SIZE, |x, y| {
            image::Luma([[0, MASK_HIDDEN, MASK_VISIBLE][((x + y) % 3) as usize]])
        })
        .save(dir.join(mask_file(i)))
        .unwrap();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(SIZE, SIZE, |x, _| {
            image::Luma([(0.4 / DEPTH_UNIT) as u16 + x as u16])
        })
        .save(dir.join(depth_file(i)))
        .unwrap();
    }
    let meta = Meta {
        format: FORMAT_I2UV.into(),
        generator: "corruption test".into(),
        generator_version: 1,
        crate_version: env!("CARGO_PKG_VERSION").into(),
        seed: 0,
        count: SAMPLES as u64,
        size: SIZE as usize,
        side: SideChoice::Both,
        occluder_rate: 0.0,
        photo_rate: 0.0,
        synergy_rate: 0.45,
        distractor_rate: 0.0,
        edge_rate: 0.0,
        backgrounds: None,
        template: TemplateMeta {
            name: "test".into(),
            hash: "0".into(),
            vertices: 8,
            fine_vertices: 12,
            faces: 0,
        },
        render_batch: 1,
        shards: vec![ShardMeta {
            file: shard_file(0),
            start: 0,
            count: SAMPLES as u64,
        }],
        depth_unit_m: DEPTH_UNIT,
        mask_visible: MASK_VISIBLE,
        mask_hidden: MASK_HIDDEN,
        conventions: String::new(),
        files: Default::default(),
        tensors: Default::default(),
    };
    std::fs::write(dir.join(META_FILE), serde_json::to_string(&meta).unwrap()).unwrap();
}

#[test]
fn corrupted_label_shards_are_refused_cleanly() {
    let dir = common::temp_dir("corrupt-shard");
    write_dataset_dir(&dir);
    let shard = dir.join(shard_file(0));
    // Both readers of the format: the training loader's dataset and eval's.
    let load = |_: &Path| -> Result<(), String> {
        let d = Dataset::open(&dir).map_err(|e| e.to_string())?;
        for i in 0..d.len() {
            d.sample(i).map_err(|e| e.to_string())?;
        }
        let gt = i2uv::eval::driver::read_i2uv(&dir).map_err(|e| e.to_string())?;
        assert_eq!(gt.len(), SAMPLES);
        Ok(())
    };
    let base = shard_bytes(&dir, Flaw::None, 4);
    std::fs::write(&shard, &base).unwrap();
    load(&shard).unwrap();
    let header = 8 + u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let mut variants = generic_variants(&base, header, 5);
    variants.extend(safetensors_variants(&base));
    for (what, flaw) in [
        ("side stored as u8", Flaw::SideAsU8),
        ("side code 7", Flaw::SideCode(7)),
        ("side code -1", Flaw::SideCode(-1)),
        ("20 joints", Flaw::Joints(20)),
        ("vertices of 2 components", Flaw::VertexPairs),
    ] {
        variants.push(variant(what, shard_bytes(&dir, flaw, 6)));
    }
    let counts = check_loader(&shard, &variants, &load);
    assert_mixed("label shard", counts, variants.len());
    common::remove_temp_dir(&dir);
}
