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
    let ss: u32 = std::env::var("SS").ok().and_then(|s| s.parse().ok()).unwrap_or(4);
    let batch: usize = std::env::var("B").ok().and_then(|s| s.parse().ok()).unwrap_or(16);
    let mut cfg = SynthConfig::new(3, size);
    cfg.msaa = ss;
    let mut g = Generator::new(&ctx, cfg, Assets::generic().unwrap(), None, batch).unwrap();
    let _ = g.generate(&ctx, 0..batch as u64).unwrap();
    let t = Instant::now();
    let scenes: Vec<_> = (0..64).map(|i| g.scene(i).unwrap()).collect();
    println!("scene sampling: {:.2} ms/sample", t.elapsed().as_secs_f64() * 1000.0 / 64.0);
    let mut r = i2uv::synth::Renderer::new(&ctx, &g.assets, size, ss, batch).unwrap();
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
    for msaa in [1u32, 4] {
        let mut cfg = SynthConfig::new(3, size);
        cfg.msaa = msaa;
        let scenes: Vec<_> = (0..64).map(|i| Scene::sample(&assets, &cfg, None, i).unwrap()).collect();
        let mut r = i2uv::synth::Renderer::new(&ctx, &assets, size, msaa, batch).unwrap();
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
    let cfg = SynthConfig { msaa: 1, ..SynthConfig::new(3, size) };
    let scenes: Vec<_> = (0..32).map(|i| Scene::sample(&assets, &cfg, None, i).unwrap()).collect();
    let mut r = i2uv::synth::Renderer::new(&ctx, &assets, size, 1, batch).unwrap();
    let base = scenes.iter().find(|s| s.look.background.kind == K::Shapes).unwrap().look.background.clone();
    let clut = scenes.iter().find(|s| s.look.background.kind == K::Clutter).unwrap().look.background.clone();
    for (name, kind) in [("gradient", K::Gradient), ("noise", K::Noise), ("stripes", K::Stripes), ("shapes", K::Shapes), ("clutter", K::Clutter)] {
        for soft in [false, true] {
            let mut g = scenes.clone();
            for s in &mut g {
                s.look.background = if kind == K::Clutter { clut.clone() } else { base.clone() };
                s.look.background.kind = kind;
                if kind == K::Noise { s.look.background.params = [6.0, 0.5, 4.0, 1.0]; }
                s.look.grade.soft = soft;
            }
            let _ = r.render(&ctx, &g[..16]).unwrap();
            let (t, c) = (Instant::now(), cpu());
            let _ = r.render(&ctx, &g).unwrap();
            println!("{name} soft {soft}: wall {:.1} ms, cpu {:.1} ms per sample", t.elapsed().as_secs_f64() * 1000.0 / 32.0, (cpu() - c) * 1000.0 / 32.0);
        }
    }
}
