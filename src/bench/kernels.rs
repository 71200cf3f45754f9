//! `i2uv bench kernels`: GFLOP/s of the conv kernel on every conv shape of the paper network.

use crate::cli::KernelBenchArgs;

pub fn run(_args: &KernelBenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet written")
}
