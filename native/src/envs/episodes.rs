//! Episodes of one task at a time on any family, what data collection steps: a MuJoCo family
//! ([`Env`]) or Meta-World ML45 on one Python worker ([`MetaWorldEpisodes`]), behind one
//! small interface. [`make`] is the one place that picks the implementation for a family.

use std::path::Path;

use super::metaworld::episodes::MetaWorldEpisodes;
use super::{Env, EnvError, EnvName, Family, StepResult, TaskParams};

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
pub trait TaskEpisodes {
    /// The parameters of a task id (written into its data file).
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError>;
    /// Starts `episode` of `task` from the reset seed `seed`.
    fn reset(&mut self, task: usize, episode: Episode, seed: u64) -> Result<&[f32], EnvError>;
    /// One step; the result says whether the episode ended.
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError>;
    /// Whether the task's success test held at some step of the current episode (Meta-World;
    /// `None` for families without one).
    fn episode_success(&self) -> Option<bool> {
        None
    }
}

impl TaskEpisodes for Box<dyn Env> {
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError> {
        self.as_ref().task_params_of(task)
    }

    fn reset(&mut self, task: usize, _episode: Episode, seed: u64) -> Result<&[f32], EnvError> {
        self.set_task(task)?;
        Ok(Env::reset(self.as_mut(), seed))
    }

    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError> {
        Env::step(self.as_mut(), action)
    }
}

/// The episodes of a family, on `task`: a MuJoCo environment from `models_dir`, or a
/// Meta-World worker (`scripts/setup-metaworld.sh` makes its Python).
pub fn make(
    env: EnvName,
    models_dir: &Path,
    task: usize,
) -> Result<Box<dyn TaskEpisodes>, EnvError> {
    match env.family() {
        Family::Mujoco(m) => Ok(Box::new(super::make(m, models_dir, task)?)),
        Family::MetaWorld => {
            env.check_task(task)?;
            Ok(Box::new(MetaWorldEpisodes::start()?))
        }
    }
}
