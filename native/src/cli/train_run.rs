//! The run arguments `meta-train` and `pearl-train` share: the family, the scale, the steps,
//! the tasks, the configuration file, the data and run folders, `--resume` and the seed.
//!
//! Each command flattens [`TrainRunArgs`] into its own arguments and words the help of
//! `--steps`, `--config`, `--data` and `--run` for itself (what a step is, which
//! configuration, which run folder). Every flag of the two commands has an explicit
//! `display_order`, so that `--help` lists the shared and the own flags interleaved as each
//! command always has (ties, such as the global `--models-dir` beside `--env`, go by name).

use std::path::PathBuf;

use clap::Args;

use super::values::env_name_parser;
use crate::train::Preset;

/// The run arguments of `meta-train` and `pearl-train`.
#[derive(Args, Debug, Clone, Default)]
pub struct TrainRunArgs {
    /// Task family (default: the --config file's, else cheetah-vel).
    #[arg(long, value_parser = env_name_parser(), display_order = 0)]
    pub env: Option<String>,
    /// Scale (default: `default`; with --config, given explicitly it replaces the file's
    /// step counts).
    #[arg(long, value_enum, display_order = 10)]
    pub preset: Option<Preset>,
    /// Override the number of training steps (1 to 100,000,000).
    #[arg(long, display_order = 30)]
    pub steps: Option<u64>,
    /// Override the evaluation interval.
    #[arg(long, display_order = 40)]
    pub eval_every: Option<u64>,
    /// Only these training tasks (comma separated).
    #[arg(long, value_delimiter = ',', display_order = 60)]
    pub train_tasks: Option<Vec<usize>>,
    /// Only these test tasks (comma separated).
    #[arg(long, value_delimiter = ',', display_order = 70)]
    pub test_tasks: Option<Vec<usize>>,
    /// A JSON file with a whole configuration (a run's config.json) to start from; flags
    /// given on the command line override it.
    #[arg(long, display_order = 90)]
    pub config: Option<PathBuf>,
    /// Offline data folder (default: `data`, or the --config file's).
    #[arg(long, display_order = 100)]
    pub data: Option<PathBuf>,
    /// Run folder (default: under runs/, named after the configuration).
    #[arg(long, display_order = 110)]
    pub run: Option<PathBuf>,
    /// Continue the run in the run folder from its last checkpoint.
    #[arg(long, display_order = 120)]
    pub resume: bool,
    /// Seed of initialisation, sampling and evaluation (default: 0, or the --config file's).
    #[arg(long, display_order = 160)]
    pub seed: Option<u64>,
}
