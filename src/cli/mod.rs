//! The `i2uv` command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::gpu::GpuContext;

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
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info => info(),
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
    Ok(())
}
