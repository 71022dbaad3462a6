//! `native export`: a run's last checkpoint as a model folder (model + one batch per test
//! task, [`crate::train::tools`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Arguments of `native export`.
#[derive(Args, Debug, Clone)]
pub struct ExportArgs {
    /// Run folder (holds `config.json` and `checkpoint.safetensors`).
    #[arg(long)]
    pub run: PathBuf,
    /// Output folder (default: `<run>/export`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace a model already in the output folder.
    #[arg(long)]
    pub force: bool,
}

/// `native export`.
pub fn run(a: &ExportArgs) -> Result<()> {
    crate::train::tools::export_command(a)
}
