//! What the `collect`, `data info` and `data import-hdf5` subcommands do (their arguments
//! are in the command layer, [`crate::cli::collect`] and [`crate::cli::data`]).

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use super::collect::{self, Algo, DefaultBackend, Mode, RunConfig, RunOptions};
use super::format::{read_task_data, TaskData};
use super::DataError;
use crate::cli::collect::{AlgoArg, CollectArgs, ModeArg, Preset};
use crate::envs::EnvName;
use crate::rl::host::CollectorEngine;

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

/// Default steps per task of each preset and mode.
pub fn preset_steps(preset: Preset, env: EnvName, mode: Mode) -> u64 {
    match (preset, mode) {
        (Preset::Paper, _) => match env {
            EnvName::MetaWorldMl45 => 5_000_000,
            EnvName::AntDir => 2_000_000,
            EnvName::WalkerParams => 1_000_000,
            _ => 2_500_000,
        },
        (Preset::Competent, _) => competent(env).map_or(4_000, |(_, steps)| steps),
        (Preset::Default, Mode::Conditioned) => 4_000,
        (Preset::Default, Mode::PerTask) => 20_000,
    }
}

/// The run configurations a `collect` command stands for.
pub fn run_configs(a: &CollectArgs) -> Result<Vec<RunConfig>, DataError> {
    let env = a.env;
    if env.data_env() != env {
        return Err(DataError::Config(format!(
            "{env} reads the data of {}: collect that family instead",
            env.data_env()
        )));
    }
    let mut tasks = a
        .tasks
        .clone()
        .unwrap_or_else(|| (0..env.num_tasks()).collect());
    let measured = competent(env);
    if a.preset == Preset::Competent && measured.is_none() {
        return Err(DataError::Config(format!(
            "--preset competent has no measured settings for {env} yet (there are for \
             cheetah-vel, cheetah-dir, ant-dir and walker-params): give --steps and --mode instead"
        )));
    }
    let mut mode = match (a.mode, a.preset) {
        (Some(ModeArg::PerTask), _) | (None, Preset::Paper) => Mode::PerTask,
        (Some(ModeArg::Conditioned), _) | (None, Preset::Default) => Mode::Conditioned,
        (None, Preset::Competent) => measured.map_or(Mode::Conditioned, |(m, _)| m),
    };
    let mut steps = a.steps;
    if a.single_task_check {
        if env != EnvName::CheetahVel {
            return Err(DataError::Config(
                "--single-task-check runs on cheetah-vel".into(),
            ));
        }
        tasks = vec![CHECK_TASK];
        mode = Mode::PerTask;
        steps = Some(steps.unwrap_or(100_000));
    }
    let algo = match a.algo {
        Some(AlgoArg::Sac) => Algo::Sac,
        Some(AlgoArg::Td3) => Algo::Td3,
        None => Algo::paper(env),
    };
    let steps = steps.unwrap_or_else(|| preset_steps(a.preset, env, mode));
    check_counts(a, &tasks, steps, mode)?;
    let make = |tasks: Vec<usize>| {
        let mut c = RunConfig::new(env, tasks, mode, algo, a.seed);
        c.steps_per_task = steps;
        if a.preset == Preset::Paper {
            c.random_steps = 10_000;
            c.checkpoint_every = 100;
        }
        if let Some(r) = a.random_steps {
            c.random_steps = r;
        }
        if let Some(u) = a.updates_per_step {
            c.updates_per_step = u;
        }
        if let Some(lr) = a.lr {
            c.td3.lr = lr;
            c.sac.lr = lr;
        }
        if let Some(e) = a.checkpoint_every {
            c.checkpoint_every = e;
        }
        c.engine = a.engine;
        c
    };
    let configs: Vec<RunConfig> = match mode {
        Mode::PerTask => tasks.into_iter().map(|t| make(vec![t])).collect(),
        Mode::Conditioned => vec![make(tasks)],
    };
    for c in &configs {
        check_run_config(c).map_err(DataError::Config)?;
    }
    Ok(configs)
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

/// Refuses counts that are zero or beyond what the collector can do: no steps, no tasks, a
/// task twice, more updates than `train_step` holds exactly (checked arithmetic, so a huge
/// `--steps` cannot wrap around the limit), more jobs than threads a machine runs.
fn check_counts(a: &CollectArgs, tasks: &[usize], steps: u64, mode: Mode) -> Result<(), DataError> {
    let config = |m: String| Err(DataError::Config(m));
    if steps == 0 {
        return config("--steps must be at least 1 (environment steps per task)".into());
    }
    if tasks.is_empty() {
        return config("--tasks names no task".into());
    }
    for (i, t) in tasks.iter().enumerate() {
        a.env.check_task(*t)?;
        if tasks[..i].contains(t) {
            return config(format!("--tasks names task {t} twice"));
        }
    }
    if a.jobs == 0 || a.jobs > crate::limits::MAX_THREADS {
        return config(format!(
            "--jobs must be in 1..={}, got {}",
            crate::limits::MAX_THREADS,
            a.jobs
        ));
    }
    if let Some(lr) = a.lr {
        if !(lr.is_finite() && lr > 0.0 && lr <= 1.0) {
            return config(format!("--lr must be a finite number in (0, 1], got {lr}"));
        }
    }
    let per_run = match mode {
        Mode::PerTask => 1,
        Mode::Conditioned => tasks.len() as u64,
    };
    let updates = u64::from(a.updates_per_step.unwrap_or(1).max(1));
    let limit = super::format::MAX_EXACT;
    match steps
        .checked_mul(per_run)
        .and_then(|n| n.checked_mul(updates))
    {
        Some(n) if n < limit => Ok(()),
        _ => config(format!(
            "--steps {steps} x {per_run} task(s) per agent x {updates} update(s) per step is \
             not below {limit} (2^24): train_step would not be exact in f32"
        )),
    }
}

/// The task files of `tasks` that already exist under `out`.
pub fn existing_task_files(out: &Path, env: EnvName, tasks: &[usize]) -> Vec<(usize, PathBuf)> {
    tasks
        .iter()
        .map(|&t| (t, super::format::task_path(out, env, t)))
        .filter(|(_, p)| p.exists())
        .collect()
}

/// What to do with task files that exist already: `--force` replaces them, `--resume` keeps
/// them and drops their tasks from the runs (a run left with no task goes), otherwise they
/// are an error that names the first file and the flags.
fn keep_existing(a: &CollectArgs, configs: Vec<RunConfig>) -> Result<Vec<RunConfig>, DataError> {
    if a.force {
        return Ok(configs);
    }
    let all: Vec<usize> = configs.iter().flat_map(|c| c.tasks.clone()).collect();
    let existing = existing_task_files(&a.out, a.env, &all);
    let Some((_, first)) = existing.first() else {
        return Ok(configs);
    };
    if !a.resume {
        return Err(DataError::Config(format!(
            "{} already exists ({} of the {} task files of this command exist): pass --force to \
             replace them, --resume to keep them and collect only the other tasks, or choose \
             another --out",
            first.display(),
            existing.len(),
            all.len()
        )));
    }
    eprintln!(
        "keeping {} existing task file(s) under {} (--resume); collecting the other tasks",
        existing.len(),
        a.out.join(a.env.as_str()).display()
    );
    Ok(configs
        .into_iter()
        .filter_map(|mut c| {
            c.tasks.retain(|t| !existing.iter().any(|(e, _)| e == t));
            (!c.tasks.is_empty()).then_some(c)
        })
        .collect())
}

fn style() -> ProgressStyle {
    ProgressStyle::with_template(
        "{prefix:>14} [{elapsed_precise}] {wide_bar} {pos}/{len} steps {per_sec} eta {eta} {msg}",
    )
    .expect("valid template")
}

/// `native collect`.
pub fn collect_command(models_dir: &Path, a: &CollectArgs) -> Result<(), DataError> {
    if a.env == EnvName::MetaWorldMl45 && a.preset == Preset::Default && a.algo.is_none() {
        return collect_metaworld(a);
    }
    let configs = keep_existing(a, run_configs(a)?)?;
    if configs.is_empty() {
        eprintln!("every task file is already there; nothing to collect");
        return Ok(());
    }
    if a.jobs > 1 && configs.len() > 1 {
        return collect_parallel(models_dir, a, &configs);
    }
    let eval_every = if a.single_task_check && a.eval_every == 0 {
        5_000
    } else {
        a.eval_every
    };
    let multi = MultiProgress::new();
    for config in configs {
        let name = config.name();
        let total = config.steps_per_task * config.tasks.len() as u64;
        let on_episode: Box<dyn FnMut(&collect::Progress)> = match &a.progress_file {
            Some(file) => {
                let file = file.clone();
                Box::new(move |p| {
                    let _ = std::fs::write(&file, format!("{} {}\n", p.env_steps, p.total_steps));
                })
            }
            None => {
                let bar = multi.add(ProgressBar::new(total));
                bar.set_style(style());
                bar.set_prefix(name.clone());
                Box::new(move |p| {
                    bar.set_position(p.env_steps.min(total));
                    let success = match p.success {
                        Some(true) => " (success)",
                        _ => "",
                    };
                    bar.set_message(format!(
                        "updates {} | task {} return {:.1}{success}",
                        p.updates, p.task, p.episode_return
                    ));
                    if p.env_steps >= total {
                        bar.finish();
                    }
                })
            }
        };
        let out = collect::run::<DefaultBackend>(
            config.clone(),
            models_dir,
            &a.out,
            RunOptions {
                resume: a.resume,
                on_episode: Some(on_episode),
                eval_every,
                on_eval: Some(Box::new(|step, ret| {
                    eprintln!("eval at {step} env steps: deterministic return {ret:.1}")
                })),
            },
        )?;
        let s = &out.stats;
        println!(
            "{name}: {} env steps, {} updates in {:.1} s ({:.0} env steps/s, {:.0} updates/s); wrote {} file(s) under {}",
            s.env_steps,
            s.updates,
            s.seconds,
            s.env_steps_per_s,
            s.updates_per_s,
            out.files.len(),
            a.out.join(config.env.as_str()).display()
        );
        for (step, ret) in &out.evals {
            println!("  eval at {step:>8} steps: return {ret:.1}");
        }
        if let Some((k, n)) = out.recent_success {
            println!("  success in {k} of the last {n} episodes");
        }
        let stats = serde_json::json!({"config": config, "stats": s, "evals": out.evals,
            "final_eval": out.final_eval, "recent_success": out.recent_success});
        let stats_path = a
            .out
            .join(config.env.as_str())
            .join(format!("collect-{name}.json"));
        super::format::write_atomic(&stats_path, stats.to_string().as_bytes())?;
        if let Some(ret) = out.final_eval {
            println!("  final deterministic return (mean of 5 episodes): {ret:.1}");
            if a.single_task_check {
                if ret >= CHECK_RETURN {
                    println!("single-task check PASSED: {ret:.1} >= {CHECK_RETURN}");
                } else {
                    return Err(DataError::Config(format!(
                        "single-task check FAILED: return {ret:.1} < {CHECK_RETURN}"
                    )));
                }
            }
        }
    }
    Ok(())
}

/// Per-task runs in child processes, at most `jobs` at a time, one bar each.
fn collect_parallel(
    models_dir: &Path,
    a: &CollectArgs,
    configs: &[RunConfig],
) -> Result<(), DataError> {
    let exe = std::env::current_exe().map_err(|e| DataError::Config(e.to_string()))?;
    let logs = a.out.join(a.env.as_str()).join("logs");
    std::fs::create_dir_all(&logs).map_err(|source| DataError::Io {
        path: logs.clone(),
        source,
    })?;
    let multi = MultiProgress::new();
    let total_bar = multi.add(ProgressBar::new(
        configs.iter().map(|c| c.steps_per_task).sum(),
    ));
    total_bar.set_style(style());
    total_bar.set_prefix("all tasks");
    let mut queue: Vec<&RunConfig> = configs.iter().rev().collect();
    let mut running: Vec<(Child, ProgressBar, PathBuf, u64)> = Vec::new();
    let mut done_steps = 0u64;
    let mut failures = Vec::new();
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < a.jobs {
            let Some(c) = queue.pop() else { break };
            let task = c.tasks[0];
            let progress = logs.join(format!("task-{task}.progress"));
            let log =
                std::fs::File::create(logs.join(format!("task-{task}.log"))).map_err(|source| {
                    DataError::Io {
                        path: logs.clone(),
                        source,
                    }
                })?;
            let mut cmd = Command::new(&exe);
            cmd.arg("--models-dir")
                .arg(models_dir)
                .arg("collect")
                .args(["--env", a.env.as_str(), "--mode", "per-task"])
                .args(["--tasks", &task.to_string()])
                .args(["--steps", &c.steps_per_task.to_string()])
                .args(["--algo", c.algo.as_str()])
                .args(["--seed", &c.seed.to_string()])
                .args(["--random-steps", &c.random_steps.to_string()])
                .args(["--updates-per-step", &c.updates_per_step.to_string()])
                .args(["--checkpoint-every", &c.checkpoint_every.to_string()])
                .args(["--engine", c.engine.as_str()])
                .args(["--eval-every", &a.eval_every.to_string()])
                .arg("--out")
                .arg(&a.out)
                .arg("--progress-file")
                .arg(&progress)
                .stdout(log.try_clone().map_err(|source| DataError::Io {
                    path: logs.clone(),
                    source,
                })?)
                .stderr(log);
            if a.resume {
                cmd.arg("--resume");
            }
            if a.force {
                cmd.arg("--force");
            }
            if let Some(lr) = a.lr {
                cmd.args(["--lr", &lr.to_string()]);
            }
            let child = cmd
                .spawn()
                .map_err(|e| DataError::Config(format!("starting {exe:?}: {e}")))?;
            let bar = multi.insert_before(&total_bar, ProgressBar::new(c.steps_per_task));
            bar.set_style(style());
            bar.set_prefix(format!("task-{task}"));
            running.push((child, bar, progress, c.steps_per_task));
        }
        std::thread::sleep(Duration::from_millis(500));
        let mut live = 0u64;
        let mut k = 0;
        while k < running.len() {
            let (child, bar, progress, steps) = &mut running[k];
            let pos = std::fs::read_to_string(&*progress)
                .ok()
                .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
                .unwrap_or(0);
            bar.set_position(pos.min(*steps));
            match child.try_wait() {
                Ok(Some(status)) => {
                    if status.success() {
                        bar.finish();
                    } else {
                        bar.abandon_with_message(format!("failed ({status}), see logs/"));
                        failures.push(bar.prefix());
                    }
                    done_steps += *steps;
                    running.remove(k);
                }
                _ => {
                    live += pos.min(*steps);
                    k += 1;
                }
            }
        }
        total_bar.set_position(done_steps + live);
    }
    total_bar.finish();
    if failures.is_empty() {
        println!(
            "all {} tasks written under {}",
            configs.len(),
            a.out.join(a.env.as_str()).display()
        );
        Ok(())
    } else {
        Err(DataError::Config(format!(
            "{} run(s) failed: {} (logs in {})",
            failures.len(),
            failures.join(", "),
            logs.display()
        )))
    }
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

/// `collect --env metaworld-ml45`: the scripted-expert buffers of [`super::expert`].
fn collect_metaworld(a: &CollectArgs) -> Result<(), DataError> {
    let unused = [
        ("--mode", a.mode.is_some()),
        ("--algo", a.algo.is_some()),
        ("--random-steps", a.random_steps.is_some()),
        ("--updates-per-step", a.updates_per_step.is_some()),
        ("--lr", a.lr.is_some()),
        ("--checkpoint-every", a.checkpoint_every.is_some()),
        ("--engine", a.engine != CollectorEngine::Host),
        ("--single-task-check", a.single_task_check),
        ("--eval-every", a.eval_every > 0),
    ];
    if let Some((flag, _)) = unused.iter().find(|(_, set)| *set) {
        return Err(DataError::Config(format!(
            "{flag} does not apply to metaworld-ml45's default buffers, which come from the \
             scripted experts; add --algo sac (or --preset paper) to collect with an RL agent"
        )));
    }
    let env = EnvName::MetaWorldMl45;
    let tasks = a
        .tasks
        .clone()
        .unwrap_or_else(|| (0..env.num_tasks()).collect());
    let mut config = super::expert::ExpertConfig::default_for(tasks);
    config.seed = a.seed;
    if let Some(steps) = a.steps {
        let len = env.episode_len() as u64;
        if steps == 0 || !steps.is_multiple_of(len) {
            return Err(DataError::Config(format!(
                "--steps for metaworld-ml45 must be a positive multiple of its {len}-step \
                 episodes, got {steps}"
            )));
        }
        config.episodes_per_task = (steps / len) as usize;
    }
    let workers = (a.jobs > 1).then_some(a.jobs);
    super::expert::collect_command(&config, &a.out, a.resume, workers)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configs(env: EnvName, preset: Preset) -> Result<Vec<RunConfig>, DataError> {
        let mut a = CollectArgs::new(env, PathBuf::from("data"));
        a.preset = preset;
        run_configs(&a)
    }

    /// `--preset competent` picks each measured family's mode and steps, and names the
    /// families it has none for.
    #[test]
    fn the_competent_preset_is_measured_per_family() {
        let ant = configs(EnvName::AntDir, Preset::Competent).unwrap();
        assert_eq!(ant.len(), 1);
        assert_eq!(
            (ant[0].mode, ant[0].steps_per_task),
            (Mode::Conditioned, 16_000)
        );
        let cheetah = configs(EnvName::CheetahDir, Preset::Competent).unwrap();
        assert_eq!(cheetah.len(), 2, "one per-task agent per direction");
        assert!(cheetah
            .iter()
            .all(|c| (c.mode, c.steps_per_task) == (Mode::PerTask, 100_000)));
        let walker = configs(EnvName::WalkerParams, Preset::Competent).unwrap();
        assert_eq!(walker[0].steps_per_task, 12_000);
        let vel = configs(EnvName::CheetahVel, Preset::Competent).unwrap();
        assert_eq!(
            (vel.len(), vel[0].mode, vel[0].steps_per_task),
            (1, Mode::Conditioned, 16_000)
        );
        let err = configs(EnvName::MetaWorldMl45, Preset::Competent).unwrap_err();
        assert!(
            err.to_string()
                .contains("no measured settings for metaworld-ml45"),
            "{err}"
        );
        assert_eq!(
            configs(EnvName::AntDir, Preset::Default).unwrap()[0].steps_per_task,
            4_000
        );
    }
}
