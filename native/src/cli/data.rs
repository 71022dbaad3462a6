//! `native data`: inspection (`data info`) and, with feature `hdf5`, import
//! (`data import-hdf5`) of offline data files ([`crate::data::commands`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Subcommand;

#[cfg(feature = "hdf5")]
use super::values::env_parser;
use crate::data::commands;
#[cfg(feature = "hdf5")]
use crate::envs::EnvName;

/// The subcommands of `native data`.
#[derive(Subcommand, Debug)]
pub enum DataCommand {
    /// Summary of a task file or of a folder of them: sizes, return per trajectory over time.
    Info {
        /// A task file, or a folder of them (`data/<env>`).
        path: PathBuf,
        /// Also the data's quality per task: the mean return of uniform random actions
        /// (10 simulated episodes, MuJoCo families), the best and the top-10 % trajectory
        /// returns of the buffer.
        #[arg(long)]
        quality: bool,
        /// With --quality: print the quality rows as JSON instead of the tables.
        #[arg(long, requires = "quality")]
        json: bool,
    },
    /// Import one of the MACAW authors' HDF5 buffers as `<out>/<env>/task-<task>.safetensors`.
    #[cfg(feature = "hdf5")]
    ImportHdf5 {
        /// The task family the buffer belongs to.
        #[arg(long, value_parser = env_parser())]
        env: EnvName,
        /// This project's task id the buffer belongs to.
        #[arg(long)]
        task: usize,
        /// The authors' buffer file (.hdf5).
        input: PathBuf,
        /// Data folder: the file goes to `<out>/<env>/task-<task>.safetensors`.
        #[arg(long, default_value = "data")]
        out: PathBuf,
        /// Replace an existing task file (without it, one is an error).
        #[arg(long)]
        force: bool,
    },
}

/// `native data ...`; `models_dir` holds the MJCF files the quality check simulates.
pub fn run(models_dir: &Path, cmd: &DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Info {
            path,
            quality,
            json,
        } => commands::info(models_dir, path, *quality, *json)?,
        #[cfg(feature = "hdf5")]
        DataCommand::ImportHdf5 {
            env,
            task,
            input,
            out,
            force,
        } => commands::import_hdf5(input, *env, *task, out, *force)?,
    }
    Ok(())
}
