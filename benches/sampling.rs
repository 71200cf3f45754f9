//! The upsampling and the affine connection's grid sampling on the shapes of `paper` at 256²,
//! batch 1: one recording per shape, replayed; median of 7 runs after one that compiles.
//!
//! `cargo bench --bench sampling`. Times are per dispatch and per output value (the upsampled
//! outputs for both kinds), so the kernels of different commits compare (docs/performance.md, "Upsampling and
//! the affine connection").

use i2uv::ops::grid_sample::grid_sample_uv;
use i2uv::ops::upsample::upsample_bilinear2x;
use i2uv::{GpuContext, Recorder, Recording, Shape, Tensor};

/// (channels, input side) of every ×2 upsampling of the decoder.
const UPSAMPLE: [(usize, usize); 9] = [
    (2048, 8),
    (512, 16),
    (256, 32),
    (128, 64),
    (64, 128),
    (3, 16),
    (3, 32),
    (3, 64),
    (3, 128),
];

/// (channels, feature side, grid side) of the affine connections A^3..A^0.
const AFFINE: [(usize, usize, usize); 4] =
    [(512, 32, 16), (256, 64, 32), (128, 128, 64), (64, 128, 128)];

fn median_ms(ctx: &GpuContext, recording: &Recording) -> f64 {
    recording.run(ctx).expect("run");
    let mut times: Vec<f64> = (0..7)
        .map(|_| {
            let start = std::time::Instant::now();
            recording.run(ctx).expect("run");
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[3]
}

fn main() -> i2uv::Result<()> {
    let ctx = GpuContext::new()?;
    println!("adapter: {} ({})", ctx.info.name, ctx.info.driver_info);
    let mut total = 0.0;
    let mut report = |name: String, recording: Recording, outputs: usize| {
        let ms = median_ms(&ctx, &recording);
        total += ms;
        println!(
            "{name:32} {ms:8.3} ms  {:6.2} ns per output",
            ms * 1e6 / outputs as f64
        );
    };
    for (c, side) in UPSAMPLE {
        let x = Tensor::filled(&ctx, Shape::new(1, c, side, side), 0.5, "x")?;
        let out = Tensor::empty(&ctx, Shape::new(1, c, 2 * side, 2 * side), "up")?;
        let mut rec = Recorder::new(&ctx);
        upsample_bilinear2x(&mut rec, &x, &out)?;
        report(
            format!("upsample {c}×{side}²"),
            rec.finish()?,
            out.shape().len(),
        );
    }
    for (c, side, grid) in AFFINE {
        let features = Tensor::filled(&ctx, Shape::new(1, c, side, side), 0.5, "features")?;
        // Positions spread over the map (and a little outside it).
        let uv: Vec<f32> = (0..3 * grid * grid)
            .map(|i| ((i * 7919) % 1100) as f32 / 1000.0 - 0.05)
            .collect();
        let uv = Tensor::from_data(&ctx, Shape::new(1, 3, grid, grid), &uv, "uv")?;
        let sampled = Tensor::empty(&ctx, Shape::new(1, c, grid, grid), "sampled")?;
        let out = Tensor::empty(&ctx, Shape::new(1, c, 2 * grid, 2 * grid), "A")?;
        let mut rec = Recorder::new(&ctx);
        grid_sample_uv(&mut rec, &features, &uv, &sampled)?;
        upsample_bilinear2x(&mut rec, &sampled, &out)?;
        report(
            format!("affine {c}×{side}² at {grid}²"),
            rec.finish()?,
            out.shape().len(),
        );
    }
    println!("total {total:.1} ms");
    Ok(())
}
