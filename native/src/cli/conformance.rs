//! `native conformance`: the core's cross-check entry point on files, the meta-gradient and
//! adapted parameters of a model on a batch file ([`crate::tools`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Arguments of `native conformance`.
#[derive(Args, Debug, Clone)]
pub struct ConformanceArgs {
    /// Model file.
    #[arg(long)]
    pub model: PathBuf,
    /// Batch file (`inner.*` and `outer.*` tensors, `[T, N, ...]`).
    #[arg(long)]
    pub batch: PathBuf,
    /// Output file: meta-gradient, adapted parameters and losses.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// `native conformance`.
pub fn run(a: &ConformanceArgs) -> Result<()> {
    crate::tools::conformance_command(a)
}
