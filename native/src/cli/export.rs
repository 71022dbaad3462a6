//! `native export`: a run's last checkpoint as a model folder (model + one batch per test
//! task, [`crate::train::export_run`]).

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
    let done = crate::train::export_run(&a.run, a.out.as_deref(), a.force)?;
    println!(
        "exported step {} of {} to {}",
        done.step,
        a.run.display(),
        done.dir.display()
    );
    Ok(())
}
