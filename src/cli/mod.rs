//! The `i2uv` command line.

pub mod hand;
pub mod infer;
pub mod photos;
pub mod synth;
pub mod train;

use std::process::ExitCode;

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use crate::cpu::HostTensor;
use crate::gpu::GpuContext;
use crate::model::weights::{read_tensor_file, write_tensor_file, Param};
use crate::model::{HandNet, ModelConfig, Weights};

#[derive(Parser)]
#[command(name = "i2uv", version, about = "I2UV-HandNet on WGSL compute shaders")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the chosen GPU adapter, backend, driver and the limits that matter.
    Info,
    /// Benchmarks: `kernels` (every conv shape of the paper network), `model` or `train`.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Write weights initialised as PyTorch initialises these layers.
    Init(InitArgs),
    /// Rewrite a weights file as f16 (for shipping) or f32, with its configuration and template;
    /// given several, write their mean.
    Convert(ConvertArgs),
    /// Run the network on tensor `image` of a safetensors file; write uv4..uv0 and sr.
    Run(RunArgs),
    /// Pose the hand template: write an OBJ or a picture (`hand import` converts a WebXR GLB).
    Hand(hand::HandArgs),
    /// A posed hand's UV position map as an image (mask shown), or as a tensor file.
    Uvmap(hand::UvmapArgs),
    /// Check the GPU forward against PyTorch fixtures (python/make_fixture.py output dirs).
    Parity(ParityArgs),
    /// Photo(s) → coarse and fine hand meshes (OBJ, GLB), joints (JSON) and an overlay PNG.
    Infer(infer::InferArgs),
    /// FreiHAND metrics (PA-MPJPE, PA-MPVPE, AUC, F@5/15) on an i2uv or FreiHAND-layout dataset.
    Eval(infer::EvalArgs),
    /// The SR evaluation of the paper's Table 3: depth RMSE / PSNR of coarse, fine, fine→coarse.
    EvalSr(infer::EvalSrArgs),
    /// 2D joints on real photos against MediaPipe's landmarks (python/mediapipe_landmarks.py),
    /// in hand-box diagonals and PCK@0.2, beside the constant mean-hand predictor.
    EvalPhotos(photos::EvalPhotosArgs),
    /// Synthetic training data: rendered hands with ground truth (`synth preview DIR`: a contact sheet).
    Synth(synth::SynthArgs),
    /// Train on the GPU kernels: `--stage affine` (encoder + AffineNet) or `--stage sr` (SRNet).
    Train(train::TrainArgs),
    /// Gradient checks of every backward op and of the whole network, as a table.
    Gradcheck(train::GradcheckArgs),
}

#[derive(Args, Debug)]
struct InitArgs {
    /// `small` or `paper`.
    #[arg(long)]
    config: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    /// Store the tensors as f16 (loaded back as f32).
    #[arg(long)]
    f16: bool,
}

#[derive(Args, Debug)]
struct ConvertArgs {
    /// The weights file to read (f32, f16 or bf16). Given several files of one configuration
    /// and template, their element-wise mean is written (weight averaging: docs/training.md,
    /// "Averaging weights").
    #[arg(required = true, num_args = 1..)]
    weights: Vec<PathBuf>,
    /// Where to write it (atomically; may be the same file).
    #[arg(long)]
    out: PathBuf,
    /// Store the tensors as f16 (else f32).
    #[arg(long)]
    f16: bool,
    /// Take the SRNet tensors (`srnet.*`) from this weights file: an SR run (`train --stage
    /// sr`) joined with affine weights trained apart.
    #[arg(long, value_name = "W")]
    srnet_from: Option<PathBuf>,
    /// Widen the backbone to this base width (a multiple of the file's), computing the same
    /// outputs: each channel copied, the weights that read it split between the copies
    /// (docs/training.md, "Widening a trained backbone").
    #[arg(long, value_name = "WIDTH")]
    backbone_width: Option<usize>,
    /// Seed of the random shares in which --backbone-width splits each weight.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args, Debug)]
struct ParityArgs {
    /// Fixture directories, each with weights.safetensors and io.safetensors.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Largest relative L2 error accepted per output.
    #[arg(long, default_value_t = 1e-4)]
    tolerance: f64,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Weights file (safetensors, i2uv format).
    #[arg(long)]
    weights: PathBuf,
    /// Safetensors file with tensor `image` [N, 3, S, S], already normalised.
    #[arg(long)]
    input: PathBuf,
    /// Where to write `uv4`, `uv3`, `uv2`, `uv1`, `uv0` and `sr`.
    #[arg(long)]
    output: PathBuf,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// GFLOP/s of the conv kernel for each conv shape of the `paper` network.
    Kernels(crate::bench::kernels::KernelBenchArgs),
    /// Whole-network forward: ms per frame, frames/s, GFLOP/s, per-part breakdown.
    Model(crate::bench::model::ModelBenchArgs),
    /// Training step: samples/s, GFLOP/s, and the time of each kernel in one step.
    Train(crate::bench::train::TrainBenchArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    // Training renders or decodes on a worker thread beside the step; see `cpu_driver_threads`.
    // Set while the process has one thread, since the environment is shared by all of them.
    if matches!(cli.command, Command::Train(_))
        && std::env::var_os(crate::gpu::CPU_DRIVER_THREADS_VAR).is_none()
    {
        let threads = crate::gpu::cpu_driver_threads().to_string();
        std::env::set_var(crate::gpu::CPU_DRIVER_THREADS_VAR, threads);
    }
    let result = match cli.command {
        Command::Info => info(),
        Command::Bench(BenchCommand::Kernels(args)) => crate::bench::kernels::run(&args),
        Command::Bench(BenchCommand::Model(args)) => crate::bench::model::run(&args),
        Command::Bench(BenchCommand::Train(args)) => crate::bench::train::run(&args),
        Command::Init(args) => init(&args),
        Command::Convert(args) => convert(&args),
        Command::Run(args) => run(&args),
        Command::Hand(args) => hand::hand(&args),
        Command::Uvmap(args) => hand::uvmap(&args),
        Command::Parity(args) => parity(&args),
        Command::Infer(args) => infer::infer(&args),
        Command::Eval(args) => infer::eval(&args),
        Command::EvalSr(args) => infer::eval_sr(&args),
        Command::EvalPhotos(args) => photos::eval_photos(&args),
        Command::Synth(args) => synth::synth(&args),
        Command::Train(args) => train::train(&args),
        Command::Gradcheck(args) => train::gradcheck(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn info() -> anyhow::Result<()> {
    let ctx = GpuContext::new()?;
    println!("{}", ctx.describe());
    if let Some(threads) = std::env::var_os(crate::gpu::CPU_DRIVER_THREADS_VAR) {
        let var = crate::gpu::CPU_DRIVER_THREADS_VAR;
        println!(
            "threads:   {var}={} (a CPU driver's compute threads)",
            threads.to_string_lossy()
        );
    }
    Ok(())
}

fn convert(args: &ConvertArgs) -> anyhow::Result<()> {
    let inputs = args
        .weights
        .iter()
        .map(|path| Ok((path.display().to_string(), Weights::load(path)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut weights = if let [(_, only)] = inputs.as_slice() {
        only.clone()
    } else {
        let named: Vec<(&str, &Weights)> = inputs.iter().map(|(n, w)| (n.as_str(), w)).collect();
        let mean = Weights::average(&named)?;
        println!("averaged {} weights files", inputs.len());
        mean
    };
    if let Some(sr) = &args.srnet_from {
        weights = weights
            .with_srnet_from(&Weights::load(sr)?)
            .with_context(|| format!("taking SRNet from {}", sr.display()))?;
    }
    if let Some(width) = args.backbone_width {
        let from = weights.config.backbone_width;
        weights = crate::model::widen_backbone(&weights, width, args.seed)?;
        println!("widened the backbone from base width {from} to {width}");
    }
    weights.save(&args.out, args.f16)?;
    println!(
        "wrote {} ({} tensors as {}, template {})",
        args.out.display(),
        weights.params.len(),
        if args.f16 { "f16" } else { "f32" },
        weights.config.template
    );
    if args.f16 {
        for name in weights.tensors_beyond_f16() {
            println!("  {name} kept as f32: it holds values beyond f16's range (±65504)");
        }
    }
    Ok(())
}

fn init(args: &InitArgs) -> anyhow::Result<()> {
    let config = ModelConfig::named(&args.config)?;
    let weights = Weights::init(&config, args.seed)?;
    weights.save(&args.out, args.f16)?;
    let count: usize = weights.params.values().map(|p| p.data.len()).sum();
    println!(
        "wrote {} ({} tensors, {:.2} M parameters, {} config, seed {})",
        args.out.display(),
        weights.params.len(),
        count as f64 / 1e6,
        args.config,
        args.seed
    );
    Ok(())
}

fn run(args: &RunArgs) -> anyhow::Result<()> {
    let weights = Weights::load(&args.weights)?;
    let (_, inputs) = read_tensor_file(&args.input)?;
    let image = inputs.get("image").with_context(|| {
        format!(
            "{}: no tensor 'image' (found: {})",
            args.input.display(),
            inputs.keys().cloned().collect::<Vec<_>>().join(", ")
        )
    })?;
    let s = weights.config.input_size;
    let &[n, c, h, w] = image.shape.as_slice() else {
        anyhow::bail!(
            "{}: 'image' has shape {:?}, expected [N, 3, {s}, {s}]",
            args.input.display(),
            image.shape
        );
    };
    if c != 3 || h != s || w != s || n == 0 {
        anyhow::bail!(
            "{}: 'image' has shape [{n}, {c}, {h}, {w}], the weights expect [N, 3, {s}, {s}]",
            args.input.display()
        );
    }
    let ctx = GpuContext::new()?;
    let net = HandNet::new(&ctx, &weights)?;
    let forward = net.plan(&ctx, n, false)?;
    forward.run(&ctx, &image.data)?;
    let out = forward.outputs(&ctx)?;
    let mut tensors = BTreeMap::new();
    let param = |t: &HostTensor| Param {
        shape: t.shape.dims().to_vec(),
        data: t.data.clone(),
    };
    for (level, t) in out.uv.iter().enumerate() {
        tensors.insert(format!("uv{level}"), param(t));
    }
    tensors.insert("sr".into(), param(&out.sr));
    let meta =
        std::collections::HashMap::from([("format".to_string(), "i2uv-outputs".to_string())]);
    write_tensor_file(&args.output, &tensors, meta)?;
    println!(
        "wrote {} (uv4..uv0, sr for {n} images)",
        args.output.display()
    );
    Ok(())
}

fn parity(args: &ParityArgs) -> anyhow::Result<()> {
    let ctx = GpuContext::new()?;
    let mut worst = 0.0f64;
    for dir in &args.dirs {
        let errors = crate::model::parity::check_fixture(&ctx, dir)?;
        let line: Vec<String> = errors.iter().map(|(k, e)| format!("{k} {e:.2e}")).collect();
        println!("{}: {}", dir.display(), line.join(", "));
        worst = errors.iter().fold(worst, |w, (_, e)| w.max(*e));
    }
    anyhow::ensure!(
        worst <= args.tolerance,
        "largest relative L2 error {worst:.3e} exceeds {:.1e}",
        args.tolerance
    );
    println!(
        "all outputs within {:.1e} (largest {worst:.2e})",
        args.tolerance
    );
    Ok(())
}
