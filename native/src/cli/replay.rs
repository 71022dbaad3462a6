//! `native replay`: re-simulates a recorded rollout and prints the largest deviation.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::Args;

use crate::envs::{self, EnvName};
use crate::record::Rollout;

/// Arguments of `native replay`.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// Rollout file written by `rollout` or `eval --out`.
    #[arg(long)]
    pub file: PathBuf,
}

/// `native replay`.
pub fn run(dir: &Path, a: &ReplayArgs) -> Result<()> {
    let file = &a.file;
    let r = Rollout::load(file)?;
    let name: EnvName = r.env.parse()?;
    let mut env = envs::make(name.mujoco()?, dir, r.task)?;
    let err = r.replay_error(env.as_mut())?;
    if !err.is_finite() {
        bail!(
            "{}: replaying gave a non-finite deviation ({err}): the file's states are not reproducible",
            file.display()
        );
    }
    println!(
        "{}: {} task {}, {} steps, largest deviation {:e}",
        file.display(),
        name,
        r.task,
        r.steps,
        err
    );
    Ok(())
}
