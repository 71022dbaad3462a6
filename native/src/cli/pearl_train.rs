//! `native pearl-train`: Offline PEARL, the task-inference baseline, on the same offline
//! data, evaluated with the same protocol ([`crate::pearl::train`]).

use std::path::Path;

use anyhow::Result;
use clap::Args;

use super::train_run::TrainRunArgs;

/// Arguments of `native pearl-train` (the shared run arguments in [`TrainRunArgs`]; the
/// display orders interleave them with this command's own, see [`super::train_run`]).
#[derive(Args, Debug, Clone)]
#[command(
    mut_arg("steps", |a| a.help("Override the number of gradient steps (1 to 100,000,000)")),
    mut_arg("config", |a| a.help(
        "A JSON file with a whole PearlTrainConfig (a run's config.json) to start from; \
         flags given on the command line override it"
    )),
    mut_arg("data", |a| a.help(
        "Offline data folder, the same as meta-train's (default: `data`, or the --config \
         file's)"
    )),
    mut_arg("run", |a| a.help("Run folder (default: runs/<env>-pearl[-tasks<n>]-seed<seed>)")),
)]
pub struct PearlTrainArgs {
    /// The arguments `meta-train` has too.
    #[command(flatten)]
    pub common: TrainRunArgs,
    /// Override the tasks per step (the meta-batch).
    #[arg(long, display_order = 50)]
    pub tasks_per_step: Option<usize>,
    /// The learner's implementation: the host engine (both cores on each step; the default
    /// of a new run) or burn's autodiff (the reference it is tested against). The results
    /// differ in f32 rounding.
    #[arg(long, value_enum, display_order = 170)]
    pub engine: Option<crate::pearl::engine::PearlEngine>,
}

/// `native pearl-train`.
pub fn run(models_dir: &Path, a: &PearlTrainArgs) -> Result<()> {
    crate::pearl::train::command(models_dir, a)
}
