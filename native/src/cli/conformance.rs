//! `native conformance`: the core's cross-check entry point on files, the meta-gradient and
//! adapted parameters of a model on a batch file.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use macaw_core::Cpu;

use crate::data::format::write_atomic;
use crate::tools::{check_conformance_batch, read_model};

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
    crate::output::check_fresh([&a.out], a.force)?;
    let model =
        std::fs::read(&a.model).with_context(|| format!("reading {}", a.model.display()))?;
    let batch =
        std::fs::read(&a.batch).with_context(|| format!("reading {}", a.batch.display()))?;
    let sizes = read_model(&a.model)?.info;
    check_conformance_batch(&batch, sizes.obs_dim, sizes.act_dim)
        .with_context(|| format!("{} is not a usable batch file", a.batch.display()))?;
    let out = macaw_core::conformance::run::<Cpu>(&model, &batch, &Default::default())
        .with_context(|| {
            format!(
                "conformance of {} on {}",
                a.model.display(),
                a.batch.display()
            )
        })?;
    write_atomic(&a.out, &out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
