//! `native rollout`: one recorded episode (qpos/qvel per step, actions, rewards) as JSON.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, ValueEnum};

use super::values::env_parser;
use crate::envs::{self, EnvName};
use crate::limits;
use crate::record::{self, SimplePolicy};

/// Arguments of `native rollout`.
#[derive(Args, Debug, Clone)]
pub struct RolloutArgs {
    /// Task family (a MuJoCo one).
    #[arg(long, value_parser = env_parser())]
    pub env: EnvName,
    /// Task id within the family (see `env-info --tasks`).
    #[arg(long)]
    pub task: usize,
    /// Output JSON file (the rollout format of native/src/record.rs).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
    /// Reset seed (also seeds the random policy).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// What chooses the actions: uniform random or all zeros.
    #[arg(long, value_enum, default_value_t = PolicyArg::Random)]
    pub policy: PolicyArg,
    /// At most this many steps (the episode also stops when it terminates; at most
    /// 1,000,000).
    #[arg(long, default_value_t = envs::EPISODE_LEN)]
    pub steps: usize,
}

/// What `--policy` chooses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PolicyArg {
    /// Uniform in [-1, 1], seeded by --seed.
    Random,
    /// All zeros.
    Zero,
}

/// `native rollout`.
pub fn run(dir: &Path, a: &RolloutArgs) -> Result<()> {
    crate::output::check_fresh([&a.out], a.force)?;
    limits::count_usize("--steps", a.steps, limits::MAX_ROLLOUT_STEPS)?;
    let mut env = envs::make(a.env.mujoco()?, dir, a.task)?;
    let policy = match a.policy {
        PolicyArg::Random => SimplePolicy::Random,
        PolicyArg::Zero => SimplePolicy::Zero,
    };
    let r = record::record_episode(env.as_mut(), a.seed, a.steps, policy)?;
    r.save(&a.out)?;
    println!(
        "{} task {} seed {}: {} steps, return {:.3} -> {}",
        a.env,
        a.task,
        a.seed,
        r.steps,
        r.total_reward,
        a.out.display()
    );
    Ok(())
}
