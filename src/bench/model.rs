//! `i2uv bench model`: the whole forward, warm-up then median, with a per-part breakdown.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::cpu::{HostTensor, Rng};
use crate::gpu::{GpuContext, Shape};
use crate::model::{HandNet, ModelConfig, Weights};

pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    let n = values.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Options of `i2uv bench model`.
#[derive(Args, Clone, Debug)]
pub struct ModelBenchArgs {
    /// `small` or `paper` (ignored with --weights).
    #[arg(long, default_value = "small")]
    pub config: String,
    /// Benchmark these weights instead of a random initialisation.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Then run one forward dispatch by dispatch and list the time per kernel file and the
    /// slowest dispatches (each dispatch pays its own submission).
    #[arg(long)]
    pub by_kernel: bool,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &ModelBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.iters >= 1, "--iters must be at least 1");
    let weights = match &args.weights {
        Some(path) => Weights::load(path)?,
        None => Weights::init(&ModelConfig::named(&args.config)?, 0)?,
    };
    let ctx = GpuContext::new()?;
    let net = HandNet::new(&ctx, &weights)?;
    let forward = net.plan(&ctx, args.batch, true)?;
    let s = weights.config.input_size;
    let image = HostTensor::normal(Shape::new(args.batch, 3, s, s), 1.0, &mut Rng::new(1));
    for _ in 0..args.warmup {
        forward.run(&ctx, &image.data)?;
    }
    let mut wall = Vec::new();
    let mut parts: Vec<Vec<f64>> = Vec::new();
    for _ in 0..args.iters {
        let t = Instant::now();
        forward.run(&ctx, &image.data)?;
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        if let Some(times) = forward.stage_times(&ctx)? {
            parts.resize(times.len(), Vec::new());
            for (i, (_, ms)) in times.iter().enumerate() {
                parts[i].push(*ms);
            }
        }
    }
    let ms = median(&mut wall);
    let per_frame = ms / args.batch as f64;
    let macs = forward.macs.total();
    let gflops = 2.0 * macs as f64 / (ms * 1e-3) / 1e9;
    let names: Vec<&str> = forward.macs.parts.iter().map(|(n, _)| n.as_str()).collect();
    let part_ms: Vec<Option<f64>> = (0..names.len())
        .map(|i| parts.get_mut(i).map(|v| median(v)))
        .collect();
    let config_name = args
        .weights
        .as_ref()
        .map_or(args.config.clone(), |p| p.display().to_string());
    if args.json {
        let breakdown: Vec<serde_json::Value> = forward
            .macs
            .parts
            .iter()
            .zip(&part_ms)
            .map(|((name, m), t)| {
                serde_json::json!({
                    "part": name, "gmac": *m as f64 / 1e9, "ms": t,
                    "gflops": t.map(|t| 2.0 * *m as f64 / (t * 1e-3) / 1e9),
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "adapter": ctx.info.name, "driver": ctx.info.driver_info, "backend": format!("{:?}", ctx.info.backend),
                "config": config_name, "batch": args.batch, "input_size": s,
                "ms_per_batch": ms, "ms_per_frame": per_frame, "fps": 1e3 / per_frame,
                "gmac_per_frame": macs as f64 / 1e9 / args.batch as f64, "gflops": gflops,
                "activation_mib": forward.activation_bytes as f64 / (1 << 20) as f64,
                "parts": breakdown,
            })
        );
        return Ok(());
    }
    println!(
        "adapter: {} ({:?}, {})",
        ctx.info.name, ctx.info.backend, ctx.info.driver_info
    );
    println!(
        "config {config_name}, batch {}, input {s}x{s}: {} dispatches, {:.1} MiB of activations",
        args.batch,
        forward.dispatch_count(),
        forward.activation_bytes as f64 / (1 << 20) as f64
    );
    println!(
        "median {ms:.2} ms per batch, {per_frame:.2} ms per frame, {:.2} frames/s, {:.3} GMAC per frame, {gflops:.1} GFLOP/s",
        1e3 / per_frame,
        macs as f64 / 1e9 / args.batch as f64,
    );
    println!(
        "{:<10} {:>10} {:>10} {:>10}",
        "part", "GMAC", "ms", "GFLOP/s"
    );
    for ((name, m), t) in forward.macs.parts.iter().zip(&part_ms) {
        match t {
            Some(t) => println!(
                "{name:<10} {:>10.3} {t:>10.2} {:>10.1}",
                *m as f64 / 1e9,
                2.0 * *m as f64 / (t * 1e-3) / 1e9
            ),
            None => println!(
                "{name:<10} {:>10.3} {:>10} {:>10}",
                *m as f64 / 1e9,
                "-",
                "-"
            ),
        }
    }
    if args.by_kernel {
        print_by_kernel(&forward.profile(&ctx)?);
    }
    Ok(())
}

/// The profiled forward's time per kernel file, and its ten slowest dispatches.
fn print_by_kernel(times: &[crate::gpu::DispatchTime]) {
    let total: f64 = times.iter().map(|d| d.ms).sum();
    let mut files: Vec<(&str, usize, f64)> = Vec::new();
    for d in times {
        match files.iter_mut().find(|f| f.0 == d.file) {
            Some(f) => {
                f.1 += 1;
                f.2 += d.ms;
            }
            None => files.push((d.file, 1, d.ms)),
        }
    }
    files.sort_by(|a, b| b.2.total_cmp(&a.2));
    println!(
        "\none forward, dispatch by dispatch ({} dispatches, {total:.0} ms with one submission each):",
        times.len()
    );
    println!(
        "{:<28} {:>6} {:>10} {:>7}",
        "kernel file", "count", "ms", "share"
    );
    for (file, count, ms) in &files {
        println!(
            "{file:<28} {count:>6} {ms:>10.1} {:>6.1}%",
            100.0 * ms / total
        );
    }
    let mut slowest: Vec<_> = times.iter().collect();
    slowest.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    println!("\nthe 10 slowest dispatches:");
    for d in slowest.iter().take(10) {
        println!(
            "{:<10} {:<26} {:<40} {:>8.1}",
            d.stage,
            d.label,
            format!("{}::{}", d.file, d.entry),
            d.ms
        );
    }
}
