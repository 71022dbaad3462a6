//! What the `data info` and `data import-hdf5` subcommands do (their arguments are in the
//! command layer, [`crate::cli::data`]), and what `collect` ([`crate::cli::collect`]) reads
//! here: the measured budgets of `--preset competent`, the check of a collector's
//! configuration and the task files already in a data folder.

use std::path::{Path, PathBuf};

use super::collect::{Mode, RunConfig};
use super::format::{read_task_data, TaskData};
use super::DataError;
use crate::envs::EnvName;

/// Cheetah-Vel task whose goal is 1.5 (v = 0.075 (i + 1)).
pub const CHECK_TASK: usize = 19;
/// Return a learned single-task policy must reach in the learning check.
pub const CHECK_RETURN: f64 = -60.0;

/// The mode and steps per task of `--preset competent` for a family, where one was measured.
pub fn competent(env: EnvName) -> Option<(Mode, u64)> {
    match env {
        EnvName::CheetahVel => Some((Mode::Conditioned, 16_000)),
        EnvName::CheetahDir => Some((Mode::PerTask, 100_000)),
        EnvName::AntDir => Some((Mode::Conditioned, 16_000)),
        EnvName::WalkerParams => Some((Mode::Conditioned, 12_000)),
        _ => None,
    }
}

/// Every number of a collection run's configuration, with named errors.
pub fn check_run_config(c: &RunConfig) -> Result<(), String> {
    use crate::limits::field;
    c.sac.validate()?;
    c.td3.validate()?;
    field::gamma("gamma", c.gamma)?;
    field::count("batch_size", c.batch_size, crate::limits::MAX_BATCH)?;
    field::count("replay_capacity", c.replay_capacity, 1 << 26)?;
    if c.replay_capacity < c.batch_size {
        return Err(format!(
            "replay_capacity ({}) is below batch_size ({})",
            c.replay_capacity, c.batch_size
        ));
    }
    if c.updates_per_step > 1_000 {
        return Err(format!(
            "--updates-per-step must be at most 1000, got {}",
            c.updates_per_step
        ));
    }
    Ok(())
}

/// The task files of `tasks` that already exist under `out`.
pub fn existing_task_files(out: &Path, env: EnvName, tasks: &[usize]) -> Vec<(usize, PathBuf)> {
    tasks
        .iter()
        .map(|&t| (t, super::format::task_path(out, env, t)))
        .filter(|(_, p)| p.exists())
        .collect()
}

/// `native data import-hdf5`: one of the MACAW authors' HDF5 buffers as
/// `<out>/<env>/task-<task>.safetensors`; an existing task file is replaced only if `force`.
#[cfg(feature = "hdf5")]
pub fn import_hdf5(
    input: &Path,
    env: EnvName,
    task: usize,
    out: &Path,
    force: bool,
) -> Result<(), DataError> {
    crate::output::check_fresh([super::format::task_path(out, env, task)], force)
        .map_err(|e| DataError::Config(e.to_string()))?;
    super::hdf5_import::import_command(input, env, task, out)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// One line per task file: transitions, trajectories, updates, mean return of the first,
/// middle and last tenth of the trajectories.
pub fn info_lines(files: &[(PathBuf, TaskData)]) -> Vec<String> {
    let mut lines = vec![format!(
        "{:<10} {:>5} {:>9} {:>6} {:>9}  {:>9} {:>9} {:>9}  {:>8} {:>8}",
        "env", "task", "steps", "trajs", "updates", "first10%", "mid10%", "last10%", "min", "max"
    )];
    for (_, d) in files {
        let r = d.trajectory_returns();
        let k = (r.len() / 10).max(1).min(r.len());
        let mid = r.len().saturating_sub(k) / 2;
        let (lo, hi) = r
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        lines.push(format!(
            "{:<10} {:>5} {:>9} {:>6} {:>9}  {:>9.1} {:>9.1} {:>9.1}  {:>8.1} {:>8.1}",
            d.meta.env,
            d.meta.task,
            d.len(),
            r.len(),
            d.train_step.last().copied().unwrap_or(0),
            mean(&r[..k]),
            mean(&r[mid..mid + k]),
            mean(&r[r.len() - k..]),
            lo,
            hi
        ));
    }
    lines
}

/// `native data info`: the summary of a task file or of a folder of them, with `quality`
/// also the data's quality per task (`models_dir` holds the MJCF files it simulates), with
/// `json` the quality rows as JSON.
pub fn info(models_dir: &Path, path: &Path, quality: bool, json: bool) -> Result<(), DataError> {
    let mut paths = Vec::new();
    if path.is_dir() {
        let rd = std::fs::read_dir(path).map_err(|source| DataError::Io {
            path: path.into(),
            source,
        })?;
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "safetensors") {
                paths.push(p);
            }
        }
        let num = |p: &PathBuf| {
            p.file_stem()
                .and_then(|s| s.to_str()?.strip_prefix("task-")?.parse::<usize>().ok())
                .unwrap_or(usize::MAX)
        };
        paths.sort_by_key(num);
    } else {
        paths.push(path.to_path_buf());
    }
    if paths.is_empty() {
        return Err(DataError::Config(format!(
            "no .safetensors files in {}",
            path.display()
        )));
    }
    let mut files = Vec::new();
    for p in paths {
        let d = read_task_data(&p)?;
        files.push((p, d));
    }
    if quality {
        let mut rows = Vec::new();
        for (p, d) in &files {
            let q = super::quality::task_quality(models_dir, d, super::quality::RANDOM_EPISODES)
                .map_err(|e| DataError::Config(format!("{}: {e:#}", p.display())))?;
            rows.push(q);
        }
        if json {
            let text = serde_json::to_string_pretty(&rows)
                .map_err(|e| DataError::Config(format!("cannot write JSON: {e}")))?;
            println!("{text}");
            return Ok(());
        }
        print_info(&files);
        println!(
            "quality: random = mean return of uniform random actions ({} episodes), \
             best / top10% = the buffer's best trajectory and its best tenth:",
            super::quality::RANDOM_EPISODES
        );
        for l in super::quality::quality_lines(&rows) {
            println!("{l}");
        }
        return Ok(());
    }
    print_info(&files);
    Ok(())
}

fn print_info(files: &[(PathBuf, TaskData)]) {
    let m = &files[0].1.meta;
    println!(
        "{} task file(s), {} transitions; algo {}, mode {}, seed {}, gamma {}",
        files.len(),
        files.iter().map(|(_, d)| d.len()).sum::<usize>(),
        m.algo,
        m.mode,
        m.seed,
        m.gamma
    );
    println!("return per trajectory (sum of rewards), mean over the first / middle / last tenth:");
    for l in info_lines(files) {
        println!("{l}");
    }
}
