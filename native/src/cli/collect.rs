//! `native collect`: offline data, SAC/TD3 agents trained per task (or one conditioned agent)
//! with their whole replay history saved: the flags resolved into the collector's
//! [`RunConfig`]s, and the collectors run in this process or as worker processes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use anyhow::Result;
use clap::{Args, ValueEnum};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use super::values::env_parser;
use crate::data::collect::{
    self as data_collect, Algo, DefaultBackend, Mode, RunConfig, RunOptions,
};
use crate::data::commands::{
    check_run_config, competent, existing_task_files, CHECK_RETURN, CHECK_TASK,
};
use crate::data::DataError;
use crate::envs::{EnvName, Family};
use crate::rl::host::CollectorEngine;

/// The budget of `collect --preset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// This repository's budget: finishes on a 2-core machine (see native/README.md).
    Default,
    /// The paper's sizes: per-task agents, 2.5M steps (Cheetah), 2M (Ant), 1M (Walker), 5M
    /// (Meta-World, SAC).
    Paper,
    /// The settings measured here to give buffers that run from random to competent on every
    /// test task (native/README.md, "Competent data"): Cheetah-Vel one conditioned agent of
    /// 16,000 steps per goal, Cheetah-Dir per-task agents of 100,000
    /// steps, Ant-Dir one conditioned agent of 16,000 steps per task, Walker-Params one
    /// conditioned agent of 12,000 steps per task (best trajectories 319-592 per 200 steps on
    /// the test tasks: one short of 350). Other families have none yet.
    Competent,
}

/// Arguments of `native collect`.
#[derive(Args, Debug, Clone)]
pub struct CollectArgs {
    /// Task family to collect data for.
    #[arg(long, value_parser = env_parser())]
    pub env: EnvName,
    /// Comma-separated task ids (default: all tasks of the family).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// Environment steps per task (default: from the preset; at least 1, and all tasks'
    /// steps times --updates-per-step below 2^24).
    #[arg(long)]
    pub steps: Option<u64>,
    /// One agent per task, or one task-conditioned agent for all (default: from the preset).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// The agent (default: the paper's choice, TD3 for Cheetah-Vel, SAC otherwise).
    #[arg(long, value_enum)]
    pub algo: Option<AlgoArg>,
    /// Data folder: files go to `<out>/<env>/task-<k>.safetensors`.
    #[arg(long, default_value = "data")]
    pub out: PathBuf,
    /// Seed of the agents, the environments' resets and the random actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Per-task mode: run this many tasks at once, each in its own process (1 to 1,024).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Continue interrupted runs from their checkpoints; task files that already exist
    /// are kept and only the other tasks are collected.
    #[arg(long)]
    pub resume: bool,
    /// Replace existing task files (without it, an existing
    /// `<out>/<env>/task-<k>.safetensors` is an error).
    #[arg(long)]
    pub force: bool,
    /// Budget: this repository's (fits a 2-core machine) or the paper's.
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    pub preset: Preset,
    /// Uniform random actions for this many first steps of each agent.
    #[arg(long)]
    pub random_steps: Option<u64>,
    /// Gradient updates per environment step.
    #[arg(long)]
    pub updates_per_step: Option<u32>,
    /// Adam learning rate of the agent (default: SAC 3e-4, TD3 3e-4; the paper's TD3
    /// table says 1e-3).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Checkpoint every this many episodes.
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// The agents' implementation: the host engine (both cores on each update) or burn's
    /// autodiff (the reference it is tested against). The data differ in f32 rounding.
    #[arg(long, value_enum, default_value_t = CollectorEngine::Host)]
    pub engine: CollectorEngine,
    /// The learning check: one agent on Cheetah-Vel goal 1.5 (task 19), 100k steps unless
    /// --steps says otherwise, deterministic evaluations every 5k steps; fails unless the
    /// final 200-step return is at least -60.
    #[arg(long)]
    pub single_task_check: bool,
    /// Evaluate the deterministic policy every this many steps (first task of the run).
    #[arg(long, default_value_t = 0)]
    pub eval_every: u64,
    /// No progress bar (write progress lines to this file instead); used by --jobs.
    #[arg(long, hide = true)]
    pub progress_file: Option<PathBuf>,
}

impl CollectArgs {
    /// The arguments of `collect --env ENV --out OUT` with every other flag at its default.
    pub fn new(env: EnvName, out: PathBuf) -> Self {
        Self {
            env,
            tasks: None,
            steps: None,
            mode: None,
            algo: None,
            out,
            seed: 0,
            jobs: 1,
            resume: false,
            force: false,
            preset: Preset::Default,
            random_steps: None,
            updates_per_step: None,
            lr: None,
            checkpoint_every: None,
            engine: CollectorEngine::Host,
            single_task_check: false,
            eval_every: 0,
            progress_file: None,
        }
    }
}

/// What `--mode` chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// One agent per task (the paper).
    PerTask,
    /// One agent for all tasks, its observation extended by the task parameters.
    Conditioned,
}

/// What `--algo` chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AlgoArg {
    /// Soft actor-critic.
    Sac,
    /// Twin delayed DDPG.
    Td3,
}

/// `native collect`.
pub fn run(models_dir: &Path, a: &CollectArgs) -> Result<()> {
    collect_command(models_dir, a)?;
    Ok(())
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
    let limit = crate::data::format::MAX_EXACT;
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
    if a.env.family() == Family::MetaWorld && a.preset == Preset::Default && a.algo.is_none() {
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
        let on_episode: Box<dyn FnMut(&data_collect::Progress)> = match &a.progress_file {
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
        let out = data_collect::run::<DefaultBackend>(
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
        crate::data::format::write_atomic(&stats_path, stats.to_string().as_bytes())?;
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

/// `collect --env metaworld-ml45`: the scripted-expert buffers of [`crate::data::expert`].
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
    let mut config = crate::data::expert::ExpertConfig::default_for(tasks);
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
    crate::data::expert::collect_command(&config, &a.out, a.resume, workers)?;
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
