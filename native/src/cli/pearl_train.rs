//! `native pearl-train`: Offline PEARL, the task-inference baseline, on the same offline
//! data, evaluated with the same protocol ([`crate::pearl::train`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use super::values::env_name_parser;
use crate::train::Preset;

/// Arguments of `native pearl-train`.
#[derive(Args, Debug, Clone)]
pub struct PearlTrainArgs {
    /// Task family (default: the --config file's, else cheetah-vel).
    #[arg(long, value_parser = env_name_parser())]
    pub env: Option<String>,
    /// Scale (default: `default`; with --config, given explicitly it replaces the file's
    /// step counts).
    #[arg(long, value_enum)]
    pub preset: Option<Preset>,
    /// Override the number of gradient steps (1 to 100,000,000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override the evaluation interval.
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Override the tasks per step (the meta-batch).
    #[arg(long)]
    pub tasks_per_step: Option<usize>,
    /// Only these training tasks (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub train_tasks: Option<Vec<usize>>,
    /// Only these test tasks (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub test_tasks: Option<Vec<usize>>,
    /// A JSON file with a whole PearlTrainConfig (a run's config.json) to start from; flags
    /// given on the command line override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Offline data folder, the same as meta-train's (default: `data`, or the --config
    /// file's).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Run folder (default: runs/<env>-pearl[-tasks<n>]-seed<seed>).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Continue the run in the run folder from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Seed of initialisation, sampling and evaluation (default: 0, or the --config file's).
    #[arg(long)]
    pub seed: Option<u64>,
}

/// `native pearl-train`.
pub fn run(models_dir: &Path, a: &PearlTrainArgs) -> Result<()> {
    crate::pearl::train::command(models_dir, a)
}
