//! Memory over repeated forwards: a real-time embedder runs the same recording for hours, so
//! the process must not grow with every frame. lavapipe (Mesa 22.3) recompiles a pipeline at
//! every bind when a loop's bound comes from uniforms alone, and keeps every variant until the
//! device is destroyed; the direct conv kernel hides its channel-loop bounds from that
//! (shaders/conv2d.wgsl, `zero`). Without it this test grew by about 300 MiB.

mod common;

use i2uv::model::network::HandNet;
use i2uv::model::{ModelConfig, Weights};

fn resident_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

#[test]
fn repeated_forwards_keep_memory_flat() {
    let ctx = common::ctx();
    let weights = Weights::init(&ModelConfig::small(), 0).unwrap();
    let net = HandNet::new(ctx, &weights).unwrap();
    let forward = net.plan(ctx, 1, false).unwrap();
    // Warm-up: first uses allocate for good (pipelines, the driver's caches).
    for _ in 0..10 {
        forward.submit_resident(ctx).unwrap();
        ctx.wait().unwrap();
    }
    let Some(before) = resident_mib() else {
        eprintln!("no /proc/self/status: nothing measured");
        return;
    };
    let runs = 60;
    for _ in 0..runs {
        forward.submit_resident(ctx).unwrap();
        ctx.wait().unwrap();
    }
    let grown = resident_mib().unwrap() - before;
    eprintln!("{runs} forwards after warm-up: {grown:+.1} MiB resident");
    assert!(grown < 32.0, "{grown:.1} MiB more after {runs} forwards");
}
