use i2uv::synth::preview::{annotate, contact_sheet, edges, Overlay};
use i2uv::synth::*;
use std::time::Instant;
#[test]
fn scratch() {
    let ctx = i2uv::GpuContext::new().unwrap();
    let size: usize = std::env::var("S").ok().and_then(|s| s.parse().ok()).unwrap_or(256);
    let n: u64 = std::env::var("N").ok().and_then(|s| s.parse().ok()).unwrap_or(16);
    let seed: u64 = std::env::var("SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let t = Instant::now();
    let mut g = Generator::generic(&ctx, SynthConfig::new(seed, size)).unwrap();
    println!("init {:?}", t.elapsed());
    let t = Instant::now();
    let samples = g.generate(&ctx, 0..n).unwrap();
    let dt = t.elapsed();
    println!("{} samples in {:?}: {:.1}/s", n, dt, n as f64 / dt.as_secs_f64());
    let e = edges(&g.assets.model.template.faces);
    let mut raw = Vec::new();
    let mut ann = Vec::new();
    for s in &samples {
        raw.push(s.image.clone());
        ann.push(annotate(&Overlay { image: &s.image, k: &s.scene.k, joints: &s.scene.joints, vertices: &s.scene.vertices, edges: &e, depth: Some(&s.depth) }));
    }
    contact_sheet(&raw, 4, 4).save("/tmp/synth_raw.png").unwrap();
    contact_sheet(&ann, 4, 4).save("/tmp/synth_ann.png").unwrap();
    let masks: Vec<_> = samples.iter().map(|s| image::DynamicImage::ImageLuma8(s.mask.clone()).to_rgb8()).collect();
    contact_sheet(&masks, 4, 4).save("/tmp/synth_mask.png").unwrap();
}
#[test]
fn timing() {
    let ctx = i2uv::GpuContext::new().unwrap();
    let size: usize = std::env::var("S").ok().and_then(|s| s.parse().ok()).unwrap_or(256);
    let batch: usize = std::env::var("B").ok().and_then(|s| s.parse().ok()).unwrap_or(16);
    let cfg = SynthConfig::new(3, size);
    let mut g = Generator::new(&ctx, cfg, Assets::generic().unwrap(), None, batch).unwrap();
    let _ = g.generate(&ctx, 0..batch as u64).unwrap();
    let t = Instant::now();
    let scenes: Vec<_> = (0..64).map(|i| g.scene(i).unwrap()).collect();
    println!("scene sampling: {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 64.0);
    let mut r = i2uv::synth::Renderer::new(&ctx, &g.assets, size, batch).unwrap();
    let _ = r.render(&ctx, &scenes[..batch]).unwrap();
    let t = Instant::now();
    let out = r.render(&ctx, &scenes).unwrap();
    println!("render only (serial): {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 64.0);
    let t = Instant::now();
    let _ = g.generate(&ctx, 100..164).unwrap();
    println!("generate (pipelined): {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 64.0);
    let t = Instant::now();
    for o in &out[..16] {
        let img = image::RgbImage::from_raw(size as u32, size as u32, o.rgb.clone()).unwrap();
        let mut bytes = Vec::new();
        let enc = image::codecs::png::PngEncoder::new_with_quality(&mut bytes, image::codecs::png::CompressionType::Fast, image::codecs::png::FilterType::Adaptive);
        img.write_with_encoder(enc).unwrap();
    }
    println!("png rgb: {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 16.0);
    let t = Instant::now();
    for o in &out[..16] {
        let img = image::RgbImage::from_raw(size as u32, size as u32, o.rgb.clone()).unwrap();
        let mut bytes = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95);
        img.write_with_encoder(enc).unwrap();
    }
    println!("jpeg rgb: {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 16.0);
}
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
#[test]
fn variants() {
    let ctx = i2uv::GpuContext::new().unwrap();
    let size = 256;
    let batch = 16;
    let assets = Assets::generic().unwrap();
    for msaa in [1u32] {
        let cfg = SynthConfig::new(3, size);
        let scenes: Vec<_> = (0..64).map(|i| Scene::sample(&assets, &cfg, None, i).unwrap()).collect();
        let mut r = i2uv::synth::Renderer::new(&ctx, &assets, size, batch).unwrap();
        let _ = r.render(&ctx, &scenes[..batch]).unwrap();
        let run = |name: &str, sc: &[Scene], r: &mut i2uv::synth::Renderer| {
            let (t, c) = (Instant::now(), cpu());
            let _ = r.render(&ctx, sc).unwrap();
            println!("msaa {msaa} {name}: wall {:.1} ms, cpu {:.1} ms per sample", t.elapsed().as_secs_f64() * 1000.0 / sc.len() as f64, (cpu() - c) * 1000.0 / sc.len() as f64);
        };
        run("all", &scenes, &mut r);
        let mut g = scenes.clone();
        for s in &mut g { s.look.background.kind = i2uv::synth::scene::BackgroundKind::Gradient; s.look.background.items.clear(); }
        run("gradient bg", &g, &mut r);
        let mut h = g.clone();
        for s in &mut h { s.look.occluders.clear(); s.look.sleeve = None; }
        run("gradient, no occluders", &h, &mut r);
        run("all again", &scenes, &mut r);
    }
}
#[test]
fn kinds() {
    use i2uv::synth::scene::BackgroundKind as K;
    let ctx = i2uv::GpuContext::new().unwrap();
    let (size, batch) = (256, 16);
    let assets = Assets::generic().unwrap();
    let cfg = SynthConfig::new(3, size);
    let scenes: Vec<_> = (0..32).map(|i| Scene::sample(&assets, &cfg, None, i).unwrap()).collect();
    let mut r = i2uv::synth::Renderer::new(&ctx, &assets, size, batch).unwrap();
    let base = scenes.iter().find(|s| s.look.background.kind == K::Shapes).unwrap().look.background.clone();
    let clut = scenes.iter().find(|s| s.look.background.kind == K::Clutter).unwrap().look.background.clone();
    for (name, kind) in [("gradient", K::Gradient), ("noise", K::Noise), ("stripes", K::Stripes), ("shapes", K::Shapes), ("clutter", K::Clutter)] {
        for soft in [0.2f32, 0.5] {
            let mut g = scenes.clone();
            for s in &mut g {
                s.look.background = if kind == K::Clutter { clut.clone() } else { base.clone() };
                s.look.background.kind = kind;
                if kind == K::Noise { s.look.background.params = [6.0, 0.5, 4.0, 1.0]; }
                s.look.grade.blur = soft;
            }
            let _ = r.render(&ctx, &g[..16]).unwrap();
            let (t, c) = (Instant::now(), cpu());
            let _ = r.render(&ctx, &g).unwrap();
            println!("{name} soft {soft}: wall {:.1} ms, cpu {:.1} ms per sample", t.elapsed().as_secs_f64() * 1000.0 / 32.0, (cpu() - c) * 1000.0 / 32.0);
        }
    }
}
#[test]
fn cap() {
    let m = i2uv::hand::HandModel::generic().unwrap();
    let t = &m.template;
    // UV islands by union-find over texture-coordinate indices.
    let mut parent: Vec<usize> = (0..t.uvs.len()).collect();
    fn find(p: &mut Vec<usize>, x: usize) -> usize { let mut x = x; while p[x] != x { p[x] = p[p[x]]; x = p[x]; } x }
    for f in &t.face_uvs { let a = find(&mut parent, f[0] as usize); for k in 1..3 { let b = find(&mut parent, f[k] as usize); parent[b] = a; } }
    let mut islands = std::collections::HashMap::new();
    for (i, f) in t.face_uvs.iter().enumerate() { let r = find(&mut parent, f[0] as usize); islands.entry(r).or_insert(Vec::new()).push(i); }
    let a = Assets::generic().unwrap();
    let arm = a.arm;
    for (r, faces) in &islands {
        let mut verts: Vec<u32> = faces.iter().flat_map(|&f| t.faces[f]).collect(); verts.sort(); verts.dedup();
        let ts: Vec<f64> = verts.iter().map(|&v| { let p = t.positions[v as usize]; (glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - arm.wrist).dot(arm.axis) }).collect();
        println!("island {r}: {} faces {} verts t {:.4}..{:.4} (cut {:.4})", faces.len(), verts.len(), ts.iter().cloned().fold(f64::MAX, f64::min), ts.iter().cloned().fold(f64::MIN, f64::max), arm.cut);
    }
    println!("arm {:?}", arm);
}
#[test]
fn rim() {
    let a = Assets::generic().unwrap();
    let arm = &a.arm;
    let m = &a.fine.mesh;
    let hand: Vec<[u32;3]> = m.faces.iter().zip(&arm.cap_faces).filter(|(_, &c)| !c).map(|(f, _)| *f).collect();
    let n = i2uv::synth::assets::normals_of(&m.positions, hand.into_iter());
    let d = |p: [f32;3]| glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let mut rows: Vec<(f64, f64)> = (0..m.vertex_count()).map(|v| ((d(m.positions[v]) - arm.wrist).dot(arm.axis), d(n[v]).dot(arm.axis))).collect();
    rows.sort_by(|a, b| b.0.total_cmp(&a.0));
    for r in rows.iter().take(80).step_by(4) { println!("t {:.4} axial {:.3}", r.0, r.1); }
    let rim: std::collections::BTreeSet<u32> = arm.rim.iter().flat_map(|&(a, b, _)| [a, b]).collect();
    for v in rim.iter().take(12) { let p = d(m.positions[*v as usize]); println!("rim {v}: t {:.4} axial {:.3}", (p - arm.wrist).dot(arm.axis), d(n[*v as usize]).dot(arm.axis)); }
}
#[test]
fn rimdetail() {
    let a = Assets::generic().unwrap();
    let arm = &a.arm;
    let m = &a.fine.mesh;
    let d = |p: [f32;3]| glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let det = a.fine.detail_offsets(&i2uv::hand::HandPose::named("relaxed").unwrap());
    let mut n = 0;
    for v in 0..m.vertex_count() {
        let t = (d(m.positions[v]) - arm.wrist).dot(arm.axis);
        if t > 0.0 && det[v].abs() > 1e-5 { n += 1; if n < 10 { println!("v {v} t {t:.4} detail {:.5}", det[v]); } }
    }
    println!("{n} vertices past the wrist joint with detail");
    // Normals with all faces vs hand faces near the rim.
    let hand: Vec<[u32;3]> = m.faces.iter().zip(&arm.cap_faces).filter(|(_, &c)| !c).map(|(f, _)| *f).collect();
    let nh = i2uv::synth::assets::normals_of(&m.positions, hand.into_iter());
    let rim: std::collections::BTreeSet<u32> = arm.rim.iter().flat_map(|&(a, b, _)| [a, b]).collect();
    // neighbours of rim vertices not in the rim
    let mut nb = std::collections::BTreeSet::new();
    for f in &m.faces { if f.iter().any(|v| rim.contains(v)) { for &v in f { if !rim.contains(&v) { nb.insert(v); } } } }
    for v in nb.iter().take(10) { let p = d(m.positions[*v as usize]); let c = p - arm.wrist; let radial = (c - arm.axis * c.dot(arm.axis)).normalize(); println!("nb {v}: t {:.4} n·axis {:.3} n·radial {:.3}", c.dot(arm.axis), d(nh[*v as usize]).dot(arm.axis), d(nh[*v as usize]).dot(radial)); }
    for v in rim.iter().take(10) { let p = d(m.positions[*v as usize]); let c = p - arm.wrist; let radial = (c - arm.axis * c.dot(arm.axis)).normalize(); println!("rim {v}: t {:.4} n·axis {:.3} n·radial {:.3}", c.dot(arm.axis), d(nh[*v as usize]).dot(arm.axis), d(nh[*v as usize]).dot(radial)); }
}
#[test]
fn junction() {
    let ctx = i2uv::GpuContext::new().unwrap();
    let assets = Assets::generic().unwrap();
    let cfg = SynthConfig::new(1, 768);
    let mut s = Scene::sample(&assets, &cfg, None, 2).unwrap();
    s.look.grade.blur = 0.0; s.look.grade.noise = 0.0;
    let mut r = i2uv::synth::Renderer::new(&ctx, &assets, 768, 1).unwrap();
    let out = r.render(&ctx, &[s]).unwrap();
    let img = image::RgbImage::from_raw(768, 768, out[0].rgb.clone()).unwrap();
    image::imageops::crop_imm(&img, 560, 250, 90, 90).to_image().save("/tmp/junction.png").unwrap();
    let big = image::imageops::resize(&image::imageops::crop_imm(&img, 560, 250, 90, 90).to_image(), 540, 540, image::imageops::FilterType::Nearest);
    big.save("/tmp/junction.png").unwrap();
}
