//! Many environments stepped at once (typically one per task), spread over a fixed pool of
//! worker threads (default: one per core).
//!
//! Actions and outputs are flat row-major arrays: `actions[i * act_dim..][..act_dim]` is
//! environment i's action, `obs[i * obs_dim..][..obs_dim]` its observation. Environments
//! are independent, so the results equal stepping them one by one (tested).

use std::sync::Mutex;

use rayon::prelude::*;

use crate::envs::{Env, EnvError, EnvName};

/// Outputs of one batched step (or reset), reused between steps.
#[derive(Clone, Debug, Default)]
pub struct BatchStep {
    pub obs: Vec<f32>,
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
}

pub struct BatchEnv {
    envs: Vec<Box<dyn Env>>,
    pool: rayon::ThreadPool,
    name: EnvName,
    threads: usize,
}

impl BatchEnv {
    /// `threads = None`: one worker per available core.
    pub fn new(envs: Vec<Box<dyn Env>>, threads: Option<usize>) -> Result<Self, EnvError> {
        let name = match envs.first() {
            Some(e) => e.name(),
            None => {
                return Err(EnvError::Batch(
                    "a batch needs at least one environment".into(),
                ))
            }
        };
        if let Some(other) = envs.iter().find(|e| e.name() != name) {
            return Err(EnvError::Batch(format!(
                "a batch holds one family; got {name} and {}",
                other.name()
            )));
        }
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("macaw-env-{i}"))
            .build()
            .map_err(|e| EnvError::Batch(format!("could not start worker threads: {e}")))?;
        Ok(Self {
            envs,
            pool,
            name,
            threads,
        })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }
    pub fn name(&self) -> EnvName {
        self.name
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn envs(&self) -> &[Box<dyn Env>] {
        &self.envs
    }
    pub fn envs_mut(&mut self) -> &mut [Box<dyn Env>] {
        &mut self.envs
    }

    fn prepare(&self, out: &mut BatchStep) {
        let n = self.envs.len();
        out.obs.resize(n * self.name.obs_dim(), 0.0);
        out.rewards.resize(n, 0.0);
        out.terminated.resize(n, false);
        out.truncated.resize(n, false);
    }

    /// Resets environment i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64], out: &mut BatchStep) -> Result<(), EnvError> {
        if seeds.len() != self.envs.len() {
            return Err(EnvError::Batch(format!(
                "{} seeds for {} environments",
                seeds.len(),
                self.envs.len()
            )));
        }
        self.prepare(out);
        let obs_dim = self.name.obs_dim();
        let envs = &mut self.envs;
        let obs = &mut out.obs;
        self.pool.install(|| {
            envs.par_iter_mut()
                .zip(obs.par_chunks_mut(obs_dim))
                .zip(seeds.par_iter())
                .for_each(|((env, o), &seed)| o.copy_from_slice(env.reset(seed)));
        });
        out.rewards.fill(0.0);
        out.terminated.fill(false);
        out.truncated.fill(false);
        Ok(())
    }

    /// Steps every environment with its action. All actions are checked first, so a bad
    /// one returns an error with no environment stepped.
    pub fn step(&mut self, actions: &[f32], out: &mut BatchStep) -> Result<(), EnvError> {
        let act_dim = self.name.act_dim();
        let obs_dim = self.name.obs_dim();
        if actions.len() != self.envs.len() * act_dim {
            return Err(EnvError::ActionLength {
                env: self.name,
                expected: self.envs.len() * act_dim,
                got: actions.len(),
            });
        }
        // Check every action first, so a bad one leaves all environments untouched.
        for a in actions.chunks(act_dim) {
            crate::envs::check_action(self.name, a)?;
        }
        self.prepare(out);
        let BatchStep {
            obs,
            rewards,
            terminated,
            truncated,
        } = out;
        // Static partition: worker thread i always steps the same contiguous chunk, so each
        // environment's data stays in one core's cache (rayon's work stealing would move
        // environments between cores every step, which measured ~40 % slower here).
        let chunk = self.envs.len().div_ceil(self.threads);
        let parts: Vec<Mutex<Part<'_>>> = self
            .envs
            .chunks_mut(chunk)
            .zip(actions.chunks(chunk * act_dim))
            .zip(obs.chunks_mut(chunk * obs_dim))
            .zip(rewards.chunks_mut(chunk))
            .zip(terminated.chunks_mut(chunk))
            .zip(truncated.chunks_mut(chunk))
            .map(
                |(((((envs, actions), obs), rewards), terminated), truncated)| {
                    Mutex::new(Part {
                        envs,
                        actions,
                        obs,
                        rewards,
                        terminated,
                        truncated,
                    })
                },
            )
            .collect();
        let results = self.pool.broadcast(|ctx| match parts.get(ctx.index()) {
            Some(part) => part
                .lock()
                .expect("a worker panicked")
                .step(act_dim, obs_dim),
            None => Ok(()),
        });
        results.into_iter().collect()
    }
}

/// The environments and output rows one worker steps.
struct Part<'a> {
    envs: &'a mut [Box<dyn Env>],
    actions: &'a [f32],
    obs: &'a mut [f32],
    rewards: &'a mut [f64],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
}

impl Part<'_> {
    fn step(&mut self, act_dim: usize, obs_dim: usize) -> Result<(), EnvError> {
        for (i, env) in self.envs.iter_mut().enumerate() {
            let s = env.step(&self.actions[i * act_dim..(i + 1) * act_dim])?;
            self.obs[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(s.obs);
            self.rewards[i] = s.reward;
            self.terminated[i] = s.terminated;
            self.truncated[i] = s.truncated;
        }
        Ok(())
    }
}
