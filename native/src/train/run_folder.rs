//! The run folder: its lock, the clean-up of killed writers' temporary files and the
//! `config.json` a resume must match.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::data::durable::{self, DirLock};
use crate::data::format::write_atomic;

/// Prepares a run folder: takes its lock (`<run>/lock`; a second writer is refused with the
/// pid of the first), removes temporary files that killed writers left, then with `resume`
/// checks that its `config.json` holds `config`; without, refuses a folder that already
/// holds a `checkpoint`; then writes `config.json`. The folder is the caller's while the
/// returned lock lives.
#[must_use = "the run folder is locked only while the returned lock lives"]
pub fn open_run_folder<C: Serialize + for<'de> Deserialize<'de> + PartialEq>(
    run_dir: &Path,
    config: &C,
    checkpoint: &Path,
    resume: bool,
) -> Result<DirLock> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let lock = DirLock::acquire(
        &run_dir.join("lock"),
        &format!("run folder {}", run_dir.display()),
    )?;
    durable::clean_stale_tmp(run_dir);
    let config_path = run_dir.join("config.json");
    if resume {
        let saved: C = serde_json::from_slice(&std::fs::read(&config_path).with_context(|| {
            format!(
                "--resume needs {} from an earlier run",
                config_path.display()
            )
        })?)
        .with_context(|| format!("{} is not this kind of run's config", config_path.display()))?;
        if &saved != config {
            bail!(
                "the run folder {} holds a run with another configuration",
                run_dir.display()
            );
        }
    } else if checkpoint.exists() {
        bail!(
            "{} already holds a run: pass --resume to continue it or choose another --run",
            run_dir.display()
        );
    } else if let Ok(bytes) = std::fs::read(&config_path) {
        if serde_json::from_slice::<C>(&bytes).is_err() {
            bail!(
                "{} holds another kind of run (its config.json is not this command's): choose another --run",
                run_dir.display()
            );
        }
    }
    write_atomic(
        &config_path,
        serde_json::to_string_pretty(config)?.as_bytes(),
    )?;
    Ok(lock)
}
