//! Criterion timings of representative conv shapes of the `paper` network (the same prepared
//! recordings as `i2uv bench kernels`): a 3×3 lateral, a decoder fuse conv reading three inputs,
//! a bottleneck 1×1, a strided 3×3, the 7×7 stem, an SRNet 5×5 and a 3-channel head.
//!
//! `cargo bench --bench kernels`; each sample is one recording submitted and waited for.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use i2uv::bench::kernels::{paper_conv_shapes, PreparedConv};
use i2uv::GpuContext;

const SHAPES: [&str; 7] = [
    "lateral.3",
    "decoder.fuse.2",
    "encoder.layer3.1.conv1",
    "encoder.layer2.0.conv2",
    "encoder.conv1",
    "srnet.conv3",
    "decoder.head.1",
];

fn convs(c: &mut Criterion) {
    let ctx = match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(e) => panic!("the kernel benches need a GPU adapter (lavapipe will do): {e}"),
    };
    eprintln!("adapter: {} ({})", ctx.info.name, ctx.info.driver_info);
    let shapes = paper_conv_shapes(256);
    let mut group = c.benchmark_group("conv2d");
    group.sample_size(10);
    for name in SHAPES {
        let shape = shapes
            .iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no conv named {name} in the paper network"));
        let prepared = PreparedConv::new(&ctx, shape, 1).expect("prepare the conv");
        // Compile the pipeline before timing.
        prepared.run(&ctx).expect("run the conv");
        group.throughput(Throughput::Elements(2 * shape.macs(1)));
        group.bench_function(name, |b| {
            b.iter(|| prepared.run(&ctx).expect("run the conv"))
        });
    }
    group.finish();
}

criterion_group!(benches, convs);
criterion_main!(benches);
