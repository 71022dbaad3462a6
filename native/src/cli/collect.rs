//! `native collect`: offline data, SAC/TD3 agents trained per task (or one conditioned agent)
//! with their whole replay history saved ([`crate::data::commands`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, ValueEnum};

use super::values::env_parser;
use crate::envs::EnvName;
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
    crate::data::commands::collect_command(models_dir, a)?;
    Ok(())
}
