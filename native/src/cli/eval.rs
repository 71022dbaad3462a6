//! `native eval`: the evaluation protocol on a model (adapt on offline data, roll out),
//! optionally with the rollouts recorded for the demos ([`crate::tools`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use super::values::env_name_parser;
use crate::train::AdaptWindow;

/// Arguments of `native eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Model file (from `meta-train` or `export`; default: the standard run's export
    /// runs/cheetah-vel-macaw-seed0/export/model.safetensors when it exists, else the
    /// committed models/cheetah-vel/model.safetensors). The model used is printed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Task family (default: the model's).
    #[arg(long, value_parser = env_name_parser())]
    pub env: Option<String>,
    /// Tasks (comma separated; default: the family's test split).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// Rollouts per task, each adapted on a fresh draw of `--batch-size` transitions (1 to
    /// 10,000).
    #[arg(long, default_value_t = 10)]
    pub rollouts: usize,
    /// Transitions per adaptation batch (1 to 1,048,576).
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Offline data folder to draw adaptation batches from.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Adapt on the exported batch files `<DIR>/task-<k>.safetensors` instead (one batch per
    /// task, the same for every rollout).
    #[arg(long)]
    pub batches: Option<PathBuf>,
    /// Adapt each of `--tasks` on the offline data of the task at the same place in this
    /// list instead of its own (comma separated, as many as `--tasks`): a control that
    /// shows how much of the adapted return comes from the task's own data.
    #[arg(long, value_delimiter = ',')]
    pub adapt_on_tasks: Option<Vec<usize>>,
    /// Draw adaptation data from a window of each buffer (`first|middle|last[:N]`).
    #[arg(long)]
    pub adapt_window: Option<AdaptWindow>,
    /// Output folder: the first adapted and unadapted rollout of every task, as
    /// `<DIR>/<env>-task<k>-adapted.json` and `-unadapted.json` (the demos replay them).
    #[arg(long, alias = "record")]
    pub out: Option<PathBuf>,
    /// Replace rollout files already in the output folder.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed of the adaptation draws and the rollouts' resets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `native eval`.
pub fn run(models_dir: &Path, a: &EvalArgs) -> Result<()> {
    crate::tools::eval_command(models_dir, a)
}
