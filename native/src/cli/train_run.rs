//! The run arguments `meta-train` and `pearl-train` share: the family, the scale, the steps,
//! the tasks, the configuration file, the data and run folders, `--resume` and the seed.
//!
//! Each command flattens [`TrainRunArgs`] into its own arguments and words the help of
//! `--steps`, `--config`, `--data` and `--run` for itself (what a step is, which
//! configuration, which run folder). Every flag of the two commands has an explicit
//! `display_order`, so that `--help` lists the shared and the own flags interleaved as each
//! command always has (ties, such as the global `--models-dir` beside `--env`, go by name).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::Args;

use super::values::env_name_parser;
use crate::envs::EnvName;
use crate::pearl::train::PearlTrainConfig;
use crate::train::{Preset, TrainConfig};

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

/// The fields of a run's configuration (`TrainConfig`, `PearlTrainConfig`) that the shared run
/// arguments set.
pub trait RunFields {
    /// Training steps, evaluation, checkpoint and log intervals, in that order.
    fn schedule(&mut self) -> [&mut u64; 4];
    /// The offline data folder.
    fn data_dir(&mut self) -> &mut PathBuf;
    /// The run's seed.
    fn seed(&mut self) -> &mut u64;
}

/// [`RunFields`] for a configuration whose fields have the shared names (`steps`,
/// `eval_every`, `checkpoint_every`, `log_every`, `data_dir`, `seed`).
macro_rules! run_fields {
    ($($config:ty),*) => {$(
        impl RunFields for $config {
            fn schedule(&mut self) -> [&mut u64; 4] {
                [
                    &mut self.steps,
                    &mut self.eval_every,
                    &mut self.checkpoint_every,
                    &mut self.log_every,
                ]
            }

            fn data_dir(&mut self) -> &mut PathBuf {
                &mut self.data_dir
            }

            fn seed(&mut self) -> &mut u64 {
                &mut self.seed
            }
        }
    )*};
}

run_fields!(TrainConfig, PearlTrainConfig);

impl TrainRunArgs {
    /// The flags on a configuration read from the `--config` file `path`, of family
    /// `file_env`: `--env` must name that family; an explicit `--preset` replaces the file's
    /// step counts with those of `preset(p)` (a configuration of that preset); `--data` and
    /// `--seed` replace the file's.
    pub fn apply_to_file<C: RunFields>(
        &self,
        config: &mut C,
        path: &Path,
        asked_env: Option<EnvName>,
        file_env: EnvName,
        preset: impl FnOnce(Preset) -> C,
    ) -> Result<()> {
        if let Some(e) = asked_env.filter(|&e| e != file_env) {
            bail!(
                "--env {e} disagrees with {}, whose env is {file_env}: leave out --env or edit the file",
                path.display()
            );
        }
        if let Some(p) = self.preset {
            let mut from = preset(p);
            for (to, from) in config.schedule().into_iter().zip(from.schedule()) {
                *to = *from;
            }
        }
        if let Some(d) = &self.data {
            *config.data_dir() = d.clone();
        }
        if let Some(s) = self.seed {
            *config.seed() = s;
        }
        Ok(())
    }

    /// `--steps` and `--eval-every` on a configuration from either source.
    pub fn apply_schedule<C: RunFields>(&self, config: &mut C) {
        let [steps, eval_every, ..] = config.schedule();
        if let Some(s) = self.steps {
            *steps = s;
        }
        if let Some(e) = self.eval_every {
            *eval_every = e;
        }
    }
}
