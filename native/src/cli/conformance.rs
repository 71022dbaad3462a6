//! `native conformance`: the core's cross-check entry point on files, the meta-gradient and
//! adapted parameters of a model on a batch file, computed by either engine of the core
//! (`--engine`, by default the host engine, the one that trains).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use macaw_core::meta::Engine;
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
    /// Which engine of the core computes the output (the same file from either): `host`
    /// (the default, the engine that meta-trains and adapts) or `tensor` (burn's autodiff).
    #[arg(long, value_enum, default_value = "host")]
    pub engine: ConformanceEngine,
}

/// Which engine of the core computes `native conformance`'s output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ConformanceEngine {
    /// The host engine (`macaw_core::host`), the one that meta-trains and adapts by default.
    #[default]
    Host,
    /// The tensor engine: burn's autodiff on the CPU backend.
    Tensor,
}

impl From<ConformanceEngine> for Engine {
    fn from(e: ConformanceEngine) -> Self {
        match e {
            ConformanceEngine::Host => Engine::Host,
            ConformanceEngine::Tensor => Engine::Tensor,
        }
    }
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
    let out = match a.engine.into() {
        Engine::Host => macaw_core::conformance::run_host(&model, &batch),
        Engine::Tensor => macaw_core::conformance::run::<Cpu>(&model, &batch, &Default::default()),
    }
    .with_context(|| {
        format!(
            "conformance of {} on {} ({} engine)",
            a.model.display(),
            a.batch.display(),
            a.engine
                .to_possible_value()
                .expect("no skipped variant")
                .get_name()
        )
    })?;
    write_atomic(&a.out, &out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
