//! Meta-World ML45 behind [`TaskEpisodes`], the interface data collection steps: one worker
//! with one slot, one task at a time.

use super::{EpisodeStart, MetaWorld, MetaWorldStep, PoolConfig, OBS_DIM};
use crate::envs::episodes::{Episode, TaskEpisodes};
use crate::envs::{EnvError, StepResult, TaskParams};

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
    pub fn start() -> Result<Self, EnvError> {
        Ok(Self {
            pool: MetaWorld::start(&PoolConfig::new(1))?,
            out: MetaWorldStep::default(),
            obs: vec![0.0; OBS_DIM],
            success: false,
        })
    }
}

impl TaskEpisodes for MetaWorldEpisodes {
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError> {
        Ok(self.pool.task_params(task)?)
    }

    fn reset(&mut self, task: usize, episode: Episode, seed: u64) -> Result<&[f32], EnvError> {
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

    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError> {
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
