//! `i2uv bench kernels`: GFLOP/s of the conv kernel on every conv shape of the paper network.
//!
//! Each shape gets random weights and inputs, one recording (built once, replayed), a few
//! untimed runs, then `iters` timed runs of submit-and-wait; the median is reported.

use std::time::Instant;

use clap::Args;

use crate::cpu::{HostTensor, Rng};
use crate::gpu::{GpuContext, Recorder, Recording, Shape, Tensor};
use crate::ops::conv2d::{
    pointwise_vecs, Activation, Conv2d, Conv2dDesc, Conv2dParams, Method, Tile,
};

/// Arithmetic ceiling of lavapipe for WGSL FMA loops (docs/performance.md), in GFLOP/s.
pub const LAVAPIPE_CEILING_GFLOPS: f64 = 45.0;

/// One distinct conv of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvShape {
    /// The first layer with this shape (weight-name style).
    pub name: String,
    pub desc: Conv2dDesc,
    /// Input height and width.
    pub h: usize,
    pub w: usize,
    /// Channel counts of the inputs read as one concatenation (sums to `desc.cin`).
    pub split: Vec<usize>,
    /// How many layers of the network have this shape.
    pub count: usize,
    /// The epilogue of the first such layer.
    pub activation: Activation,
    pub residual: bool,
}

impl ConvShape {
    pub fn macs(&self, batch: usize) -> u64 {
        self.desc.macs(batch, self.h, self.w)
    }
}

/// Widths of the `paper` configuration (docs/conventions.md §2).
const ENCODER: [usize; 5] = [64, 128, 256, 512, 1024];
const DECODER: [usize; 5] = [32, 64, 128, 256, 512];
const SRNET: [usize; 2] = [64, 32];
/// ResNet-50: bottleneck widths and block counts of layer1..layer4.
const RESNET50: [(usize, usize); 4] = [(64, 3), (128, 4), (256, 6), (512, 3)];

/// Every conv of the `paper` network (ResNet-50 encoder, laterals, decoder, heads, SRNet) for an
/// input of `size`², identical shapes merged with a count, in network order.
pub fn paper_conv_shapes(size: usize) -> Vec<ConvShape> {
    let mut all: Vec<ConvShape> = Vec::new();
    let conv = |cin, cout, kernel, stride, pad| Conv2dDesc {
        cin,
        cout,
        kernel,
        stride,
        pad,
    };
    let mut push = |name: String,
                    desc: Conv2dDesc,
                    hw: usize,
                    split: Vec<usize>,
                    activation: Activation,
                    residual: bool| {
        if let Some(s) = all
            .iter_mut()
            .find(|s| s.desc == desc && s.h == hw && s.w == hw && s.split == split)
        {
            s.count += 1;
        } else {
            all.push(ConvShape {
                name,
                desc,
                h: hw,
                w: hw,
                split,
                count: 1,
                activation,
                residual,
            });
        }
    };
    use Activation::{None as Linear, Relu, Sigmoid};

    // Encoder: stem, then bottlenecks (torchvision v1.5: the stride is on the 3×3).
    push(
        "encoder.conv1".into(),
        conv(3, 64, 7, 2, 3),
        size,
        vec![3],
        Relu,
        false,
    );
    let mut channels = 64;
    let mut hw = size / 4;
    for (l, &(width, blocks)) in RESNET50.iter().enumerate() {
        let stride = if l == 0 { 1 } else { 2 };
        for b in 0..blocks {
            let (s, hin) = if b == 0 {
                (stride, hw)
            } else {
                (1, hw / stride)
            };
            let hout = hin / s;
            let p = format!("encoder.layer{}.{b}", l + 1);
            let cin = if b == 0 { channels } else { width * 4 };
            push(
                format!("{p}.conv1"),
                conv(cin, width, 1, 1, 0),
                hin,
                vec![cin],
                Relu,
                false,
            );
            push(
                format!("{p}.conv2"),
                conv(width, width, 3, s, 1),
                hin,
                vec![width],
                Relu,
                false,
            );
            push(
                format!("{p}.conv3"),
                conv(width, width * 4, 1, 1, 0),
                hout,
                vec![width],
                Relu,
                true,
            );
            if b == 0 {
                push(
                    format!("{p}.downsample.0"),
                    conv(cin, width * 4, 1, s, 0),
                    hin,
                    vec![cin],
                    Linear,
                    false,
                );
            }
        }
        channels = width * 4;
        hw /= stride;
    }

    // Laterals E^k = Conv3×3(C_k): C1 is the stem output at S/2, C2..C5 the layer outputs.
    let taps = [64, 256, 512, 1024, 2048];
    for k in 0..5 {
        let hw = size >> (k + 1);
        push(
            format!("lateral.{}", k + 1),
            conv(taps[k], ENCODER[k], 3, 1, 1),
            hw,
            vec![taps[k]],
            Linear,
            false,
        );
    }

    // Decoder: D^i, D'^i and I^i live at S / 2^i.
    for i in (0..5).rev() {
        let hw = size >> i;
        let up_in = if i == 4 { ENCODER[4] } else { DECODER[i + 1] };
        push(
            format!("decoder.up.{i}"),
            conv(up_in, DECODER[i], 3, 1, 1),
            hw,
            vec![up_in],
            Relu,
            false,
        );
        if i < 4 {
            let split = vec![ENCODER[i], DECODER[i], 3];
            push(
                format!("decoder.fuse.{i}"),
                conv(split.iter().sum(), DECODER[i], 3, 1, 1),
                hw,
                split,
                Relu,
                false,
            );
        }
        push(
            format!("decoder.head.{i}"),
            conv(DECODER[i], 3, 3, 1, 1),
            hw,
            vec![DECODER[i]],
            Sigmoid,
            false,
        );
    }

    // SRNet 9-5-5 at full resolution, residual on the last conv.
    push(
        "srnet.conv1".into(),
        conv(3, SRNET[0], 9, 1, 4),
        size,
        vec![3],
        Relu,
        false,
    );
    push(
        "srnet.conv2".into(),
        conv(SRNET[0], SRNET[1], 5, 1, 2),
        size,
        vec![SRNET[0]],
        Relu,
        false,
    );
    push(
        "srnet.conv3".into(),
        conv(SRNET[1], 3, 5, 1, 2),
        size,
        vec![SRNET[1]],
        Linear,
        true,
    );
    all
}

/// A conv ready to be timed: its layer, tensors and one recording of its dispatch.
pub struct PreparedConv {
    pub shape: ConvShape,
    pub batch: usize,
    pub layer: Conv2d,
    pub recording: Recording,
    _tensors: Vec<Tensor>,
}

impl PreparedConv {
    /// Random weights (He-scaled) and inputs in [-1, 1), the adapter's default tile.
    pub fn new(ctx: &GpuContext, shape: &ConvShape, batch: usize) -> anyhow::Result<Self> {
        Self::with_tile(ctx, shape, batch, None, None, None)
    }

    /// Like [`PreparedConv::new`] with an explicit register block, method and weight sharing
    /// (`None`: the adapter's choice). A method that cannot compute the shape gives way to the
    /// direct one.
    pub fn with_tile(
        ctx: &GpuContext,
        shape: &ConvShape,
        batch: usize,
        tile: Option<Tile>,
        method: Option<Method>,
        shared_weights: Option<bool>,
    ) -> anyhow::Result<Self> {
        let d = shape.desc;
        let mut rng = Rng::new(0x5eed ^ d.macs(1, shape.h, shape.w));
        let fan_in = (d.cin * d.kernel * d.kernel) as f32;
        let weight = HostTensor::normal(
            Shape::new(d.cout, d.cin, d.kernel, d.kernel),
            (2.0 / fan_in).sqrt(),
            &mut rng,
        )
        .data;
        let scale = (0..d.cout).map(|_| rng.uniform(0.5, 1.5)).collect();
        let shift = (0..d.cout).map(|_| rng.uniform(-0.1, 0.1)).collect();
        let params = Conv2dParams {
            desc: d,
            weight,
            scale,
            shift,
            activation: shape.activation,
        };
        let method = method.filter(|m| m.applies(&d));
        let layer = match (tile, method) {
            (None, None) => Conv2d::new(ctx, &params)?,
            (tile, method) => {
                let method = method.unwrap_or_else(|| Method::choose(ctx, &d));
                let tile = tile.unwrap_or_else(|| Tile::for_method(ctx.profile, &d, method));
                Conv2d::with_method(ctx, &params, tile, method)?
            }
        };
        let layer = match shared_weights {
            Some(on) => layer.with_shared_weights(ctx, on)?,
            None => layer,
        };
        let mut tensors = Vec::new();
        for &c in &shape.split {
            let s = Shape::new(batch, c, shape.h, shape.w);
            tensors.push(Tensor::from_host(
                ctx,
                &HostTensor::uniform(s, -1.0, 1.0, &mut rng),
                "bench input",
            )?);
        }
        let out_shape =
            layer.output_shape(&tensors.iter().map(|t| t.shape()).collect::<Vec<_>>())?;
        let out = Tensor::empty(ctx, out_shape, "bench output")?;
        let residual = if shape.residual {
            Some(Tensor::from_host(
                ctx,
                &HostTensor::uniform(out_shape, -1.0, 1.0, &mut rng),
                "bench residual",
            )?)
        } else {
            None
        };
        let mut rec = Recorder::new(ctx);
        let inputs: Vec<&Tensor> = tensors.iter().collect();
        layer.record(&mut rec, &inputs, residual.as_ref(), &out)?;
        let recording = rec.finish()?;
        tensors.push(out);
        tensors.extend(residual);
        Ok(Self {
            shape: shape.clone(),
            batch,
            layer,
            recording,
            _tensors: tensors,
        })
    }

    /// Shape of the (first) input tensor.
    pub fn input_shape(&self) -> Shape {
        Shape::new(self.batch, self.shape.split[0], self.shape.h, self.shape.w)
    }

    /// The register block the recording dispatches.
    pub fn tile(&self) -> Tile {
        self.layer.launch_tile(self.input_shape())
    }

    /// One submission of the recording, waited for.
    pub fn run(&self, ctx: &GpuContext) -> anyhow::Result<()> {
        Ok(self.recording.run(ctx)?)
    }

    /// Median wall time of `iters` runs after `warmup` untimed ones, in milliseconds.
    pub fn median_ms(&self, ctx: &GpuContext, warmup: usize, iters: usize) -> anyhow::Result<f64> {
        Ok(self.time(ctx, warmup, iters)?.wall_ms)
    }

    /// Median wall time and median process CPU time of `iters` runs after `warmup` untimed ones.
    pub fn time(&self, ctx: &GpuContext, warmup: usize, iters: usize) -> anyhow::Result<Timing> {
        for _ in 0..warmup {
            self.run(ctx)?;
        }
        let mut wall = Vec::with_capacity(iters.max(1));
        let mut cpu = Vec::with_capacity(iters.max(1));
        for _ in 0..iters.max(1) {
            let c = process_cpu_ns();
            let t = Instant::now();
            self.run(ctx)?;
            wall.push(t.elapsed().as_secs_f64() * 1e3);
            if let (Some(a), Some(b)) = (c, process_cpu_ns()) {
                cpu.push(b.saturating_sub(a) as f64 * 1e-6);
            }
        }
        Ok(Timing {
            wall_ms: median(&mut wall),
            cpu_ms: (!cpu.is_empty()).then(|| median(&mut cpu)),
        })
    }

    pub fn gflops(&self, ms: f64) -> f64 {
        2.0 * self.shape.macs(self.batch) as f64 / (ms * 1e6)
    }
}

/// Timings of one conv.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    /// Median wall time of a submit-and-wait, in ms.
    pub wall_ms: f64,
    /// Median CPU time the whole process (lavapipe's worker threads included) spent per run, in
    /// ms, where the OS reports it (Linux). On a CPU adapter shared with other work, this divided
    /// by the core count is a steadier figure than the wall time.
    pub cpu_ms: Option<f64>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// CPU time of every thread of this process so far, in ns (Linux: /proc/self/task/*/schedstat).
fn process_cpu_ns() -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total)
}

/// `CV,UNITS,WG` → a tile (validated when the conv is built).
fn parse_tile(text: &str) -> anyhow::Result<Tile> {
    let v: Vec<usize> = text
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--tile {text}: {e} (expected CV,UNITS,WG)"))?;
    let [cv, units, wg] = v[..] else {
        anyhow::bail!("--tile {text}: expected three numbers CV,UNITS,WG");
    };
    Ok(Tile {
        cv,
        units,
        wg: wg as u32,
    })
}

/// Options of `i2uv bench kernels`.
#[derive(Args, Clone, Debug)]
pub struct KernelBenchArgs {
    /// Network input size S (shapes follow docs/conventions.md §2 at this size).
    #[arg(long, default_value_t = 256)]
    pub size: usize,
    /// Batch size.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Untimed runs before measuring.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Timed runs; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Only shapes whose name contains this.
    #[arg(long)]
    pub filter: Option<String>,
    /// Override the register block for every shape: `CV,UNITS,WG` (output-channel vec4s 1–4,
    /// rows of 8 pixels 1–4, workgroup size), for tuning `Tile::choose`.
    #[arg(long)]
    pub tile: Option<String>,
    /// Override the method where it applies (`winograd`: 3×3 stride-1 convs; `pointwise`: 1×1 convs); by default
    /// each conv uses the adapter's choice (`Method::choose`).
    #[arg(long, value_enum)]
    pub method: Option<ConvMethod>,
    /// Turn off the direct kernel's shared weight loads (block column `S`; on by default on
    /// lavapipe), for A/B runs.
    #[arg(long)]
    pub no_shared_weights: bool,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
}

/// `--method` of `bench kernels`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ConvMethod {
    Direct,
    Winograd,
    Pointwise,
}

impl From<ConvMethod> for crate::ops::conv2d::Method {
    fn from(m: ConvMethod) -> Self {
        match m {
            ConvMethod::Direct => Self::Direct,
            ConvMethod::Winograd => Self::Winograd,
            ConvMethod::Pointwise => Self::Pointwise,
        }
    }
}

pub fn run(args: &KernelBenchArgs) -> anyhow::Result<()> {
    if args.size == 0 || args.size % 32 != 0 {
        anyhow::bail!(
            "--size must be a positive multiple of 32, got {}",
            args.size
        );
    }
    if args.batch == 0 {
        anyhow::bail!("--batch must be at least 1");
    }
    let tile = args.tile.as_deref().map(parse_tile).transpose()?;
    let ctx = GpuContext::new()?;
    let is_cpu = ctx.info.device_type == wgpu::DeviceType::Cpu;
    // On a CPU adapter the process's CPU time over the cores is reported too: on a machine
    // shared with other work it is steadier than the wall time.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    let shapes: Vec<ConvShape> = paper_conv_shapes(args.size)
        .into_iter()
        .filter(|s| args.filter.as_deref().is_none_or(|f| s.name.contains(f)))
        .collect();
    if shapes.is_empty() {
        anyhow::bail!(
            "no conv shape name contains '{}'",
            args.filter.as_deref().unwrap_or_default()
        );
    }
    if args.json {
        let meta = serde_json::json!({
            "adapter": ctx.info.name,
            "device_type": format!("{:?}", ctx.info.device_type),
            "backend": format!("{:?}", ctx.info.backend),
            "driver": ctx.info.driver,
            "driver_info": ctx.info.driver_info,
            "profile": format!("{:?}", ctx.profile),
            "size": args.size,
            "batch": args.batch,
            "warmup": args.warmup,
            "iters": args.iters,
            "cores": cores,
        });
        println!("{meta}");
    } else {
        println!(
            "adapter: {} ({:?}, {:?})\ndriver:  {} {}\nprofile: {:?} kernels; size {}, batch {}, \
             warmup {}, iters {} (medians)",
            ctx.info.name,
            ctx.info.device_type,
            ctx.info.backend,
            ctx.info.driver,
            ctx.info.driver_info,
            ctx.profile,
            args.size,
            args.batch,
            args.warmup,
            args.iters
        );
        if is_cpu {
            println!(
                "ceiling: share of the {LAVAPIPE_CEILING_GFLOPS} GFLOP/s lavapipe ceiling; \
                 cpu GF/s: the same work over the process's CPU time / {cores} cores"
            );
        }
        println!(
            "{:<28} {:>18} {:>11} {:>2} {:>2} {:>3} {:>9} {:>8}{} {:>9}",
            "name",
            "input",
            "cin→cout",
            "k",
            "s",
            "n",
            "ms",
            "GFLOP/s",
            if is_cpu { "  ceiling cpu GF/s" } else { "" },
            "block"
        );
    }
    let mut frame_ms = 0.0;
    let mut frame_cpu_ms = 0.0;
    let mut frame_macs = 0u64;
    for shape in &shapes {
        let method = args.method.map(Method::from);
        let share = args.no_shared_weights.then_some(false);
        let prepared = PreparedConv::with_tile(&ctx, shape, args.batch, tile, method, share)?;
        let timing = prepared.time(&ctx, args.warmup, args.iters)?;
        let ms = timing.wall_ms;
        let gflops = prepared.gflops(ms);
        let cpu_gflops = timing
            .cpu_ms
            .filter(|_| is_cpu)
            .map(|c| prepared.gflops(c / cores));
        frame_ms += ms * shape.count as f64;
        frame_cpu_ms += timing.cpu_ms.unwrap_or(0.0) * shape.count as f64;
        frame_macs += shape.macs(args.batch) * shape.count as u64;
        let d = shape.desc;
        let split: Vec<String> = shape.split.iter().map(|c| c.to_string()).collect();
        let input = format!("{}×{}×{}×{}", args.batch, split.join("+"), shape.h, shape.w);
        let tile = prepared.tile();
        let block = if prepared.layer.is_fast_path(prepared.input_shape()) {
            let input = prepared.input_shape();
            match prepared.layer.launch_method(input) {
                Method::Winograd => format!("W {}×{}/{}", tile.cv * 4, tile.units * 8, tile.wg),
                Method::Pointwise => {
                    let vecs = pointwise_vecs(d.cout).unwrap_or(4);
                    format!("P {}×8/{}", vecs * 4, tile.wg)
                }
                Method::Direct => {
                    let s = if prepared.layer.shares_weights(input) {
                        "S "
                    } else {
                        ""
                    };
                    format!("{s}{}×{}/{}", tile.cv * 4, tile.units * 8, tile.wg)
                }
            }
        } else {
            "generic".to_string()
        };
        if args.json {
            let row = serde_json::json!({
                "name": shape.name,
                "input": [args.batch, d.cin, shape.h, shape.w],
                "split": shape.split,
                "cin": d.cin,
                "cout": d.cout,
                "kernel": d.kernel,
                "stride": d.stride,
                "pad": d.pad,
                "count": shape.count,
                "macs": shape.macs(args.batch),
                "ms": ms,
                "gflops": gflops,
                "ceiling_fraction": is_cpu.then(|| gflops / LAVAPIPE_CEILING_GFLOPS),
                "cpu_ms": timing.cpu_ms.filter(|_| is_cpu),
                "cpu_gflops": cpu_gflops,
                "block": block,
            });
            println!("{row}");
        } else {
            let cpu_columns = if is_cpu {
                format!(
                    "  {:>6.1}% {:>8}",
                    100.0 * gflops / LAVAPIPE_CEILING_GFLOPS,
                    cpu_gflops.map_or("-".to_string(), |g| format!("{g:.2}"))
                )
            } else {
                String::new()
            };
            println!(
                "{:<28} {:>18} {:>11} {:>2} {:>2} {:>3} {:>9.3} {:>8.2}{} {:>9}",
                shape.name,
                input,
                format!("{}→{}", d.cin, d.cout),
                d.kernel,
                d.stride,
                shape.count,
                ms,
                gflops,
                cpu_columns,
                block
            );
        }
    }
    let flops = 2.0 * frame_macs as f64;
    let total_gflops = flops / (frame_ms * 1e6);
    let cpu_total = (is_cpu && frame_cpu_ms > 0.0).then(|| flops / (frame_cpu_ms / cores * 1e6));
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "total_ms": frame_ms,
                "total_macs": frame_macs,
                "total_gflops": total_gflops,
                "total_cpu_gflops": cpu_total,
            })
        );
    } else {
        println!(
            "all convs of one frame (counts applied): {:.1} ms, {:.2} GMAC, {:.2} GFLOP/s{}",
            frame_ms,
            frame_macs as f64 * 1e-9,
            total_gflops,
            cpu_total.map_or(String::new(), |g| format!(" ({g:.2} GFLOP/s of CPU time)"))
        );
    }
    Ok(())
}
