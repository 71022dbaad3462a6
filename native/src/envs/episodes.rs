//! The environments the collector's RL agents step: a MuJoCo family ([`Env`]) or Meta-World
//! ML45 on one Python worker ([`MetaWorldEpisodes`]), behind one small interface.

use std::path::Path;

use super::DataError;
use crate::envs::metaworld::{EpisodeStart, MetaWorld, MetaWorldStep, PoolConfig, OBS_DIM};
use crate::envs::{self, Env, EnvName, StepResult, TaskParams};

/// Which episode a reset starts: the collection's `n`-th of the task, or the `n`-th
/// evaluation episode (Meta-World picks its setup from this; the MuJoCo families ignore it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Episode {
    /// The task's `n`-th collected episode.
    Collect(u64),
    /// The `n`-th evaluation episode.
    Evaluate(u64),
}

/// What the collector needs of an environment: episodes of one task at a time.
pub trait CollectEnv {
    /// The parameters of a task id (written into its data file).
    fn task_params_of(&self, task: usize) -> Result<TaskParams, DataError>;
    /// Starts `episode` of `task` from the reset seed `seed`.
    fn reset(&mut self, task: usize, episode: Episode, seed: u64) -> Result<&[f32], DataError>;
    /// One step; the result says whether the episode ended.
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, DataError>;
    /// Whether the task's success test held at some step of the current episode (Meta-World;
    /// `None` for families without one).
    fn episode_success(&self) -> Option<bool> {
        None
    }
}

impl CollectEnv for Box<dyn Env> {
    fn task_params_of(&self, task: usize) -> Result<TaskParams, DataError> {
        Ok(self.as_ref().task_params_of(task)?)
    }

    fn reset(&mut self, task: usize, _episode: Episode, seed: u64) -> Result<&[f32], DataError> {
        self.set_task(task)?;
        Ok(Env::reset(self.as_mut(), seed))
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, DataError> {
        Ok(Env::step(self.as_mut(), action)?)
    }
}

/// Meta-World ML45 on a pool of one worker with one slot. Collected episode `e` of a class
/// uses the class's setup `e mod 50`, as the scripted-expert buffers do, so a buffer holds
/// many goal and object positions; evaluation episode `r` uses [`MetaWorld::held_out_setup`],
/// as meta-training's evaluation does. Episodes end after 150 steps and never terminate.
pub struct MetaWorldEpisodes {
    pool: MetaWorld,
    out: MetaWorldStep,
    obs: Vec<f32>,
    success: bool,
}

impl MetaWorldEpisodes {
    /// Starts the worker (`scripts/setup-metaworld.sh` makes its Python).
    pub fn start() -> Result<Self, DataError> {
        Ok(Self {
            pool: MetaWorld::start(&PoolConfig::new(1))?,
            out: MetaWorldStep::default(),
            obs: vec![0.0; OBS_DIM],
            success: false,
        })
    }
}

impl CollectEnv for MetaWorldEpisodes {
    fn task_params_of(&self, task: usize) -> Result<TaskParams, DataError> {
        Ok(self.pool.task_params(task)?)
    }

    fn reset(&mut self, task: usize, episode: Episode, seed: u64) -> Result<&[f32], DataError> {
        let setup = match episode {
            Episode::Collect(e) => (e % self.pool.setups_per_class() as u64) as usize,
            Episode::Evaluate(r) => self.pool.held_out_setup(r as usize),
        };
        let start = EpisodeStart {
            task,
            setup,
            // gymnasium's seeds must fit a signed 64-bit integer.
            seed: seed >> 1,
        };
        self.pool.reset(&[start], &mut self.out)?;
        self.success = false;
        self.out.obs_f32(0, &mut self.obs);
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, DataError> {
        self.pool.step(action, &mut self.out)?;
        self.success |= self.out.success[0];
        self.out.obs_f32(0, &mut self.obs);
        Ok(StepResult {
            obs: &self.obs,
            reward: self.out.rewards[0],
            terminated: false,
            truncated: self.out.truncated,
        })
    }

    fn episode_success(&self) -> Option<bool> {
        Some(self.success)
    }
}

/// The collector's environment for a family, on `task`.
pub fn make(
    env: EnvName,
    models_dir: &Path,
    task: usize,
) -> Result<Box<dyn CollectEnv>, DataError> {
    if env.is_mujoco() {
        Ok(Box::new(envs::make(env, models_dir, task)?))
    } else {
        env.check_task(task)?;
        Ok(Box::new(MetaWorldEpisodes::start()?))
    }
}
