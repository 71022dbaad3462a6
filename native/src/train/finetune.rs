//! Online fine-tuning after offline adaptation (the paper's appendix D.4, Table 2): adapt on
//! 256 offline transitions of the test task, then alternate one 200-step trajectory of the
//! current policy (Gaussian with the policy's fixed std) and 100 gradient steps of the MACAW
//! losses (MC value regression, AWR with advantages from the current value function) on
//! everything gathered so far, the offline batch included; no training until 5 online
//! trajectories are in. Learning rates and batch size are those of the outer loop (value
//! 1e-5, policy 1e-4, 256 transitions). The deterministic return is reported at the chosen
//! numbers of extra environment steps.

use std::path::Path;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use macaw_core::baseline::{FineTuneConfig, MultiTaskLearner};
use macaw_core::batch::{TaskBuffer, Trajectory};
use macaw_core::{Actor, Adapter, Cpu, HostBatch, MacawModel, TaskBatch};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::eval::rollout;
use crate::envs::{self, EnvName};

/// Settings of online fine-tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FineTuneOnline {
    /// Extra environment steps after which the return is reported (ascending; the last is
    /// the budget).
    pub report_at: Vec<u64>,
    /// Gradient steps after each trajectory.
    pub grad_steps: usize,
    /// Online trajectories gathered before the first gradient step.
    pub warmup_trajectories: usize,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Offline transitions of the initial adaptation.
    pub offline_batch: usize,
    /// Deterministic rollouts averaged for each reported return.
    pub eval_rollouts: usize,
    /// Seed of the offline batch, the exploration noise and the resets.
    pub seed: u64,
}

impl Default for FineTuneOnline {
    fn default() -> Self {
        Self {
            report_at: vec![0, 20_000],
            grad_steps: 100,
            warmup_trajectories: 5,
            batch_size: 256,
            offline_batch: 256,
            eval_rollouts: 10,
            seed: 0,
        }
    }
}

/// Returns of one task after 0, ... extra environment steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskCurve {
    /// Task id.
    pub task: usize,
    /// `(extra environment steps, mean deterministic return)`.
    pub returns: Vec<(u64, f64)>,
}

/// Mean return of `n` deterministic episodes of `actor` on `task`.
pub(crate) fn mean_return(
    env: EnvName,
    models_dir: &Path,
    task: usize,
    actor: &mut Actor,
    n: usize,
    seed: u64,
) -> Result<f64> {
    let mut sum = 0.0;
    for i in 0..n {
        sum += rollout(
            env,
            models_dir,
            task,
            actor,
            seed.wrapping_add(i as u64),
            None,
        )?
        .0;
    }
    Ok(sum / n.max(1) as f64)
}

/// One episode of at most [`envs::EPISODE_LEN`] steps from a reset with `reset_seed`, each
/// action from `policy(observation)`.
pub(crate) fn episode(
    env: &mut dyn envs::Env,
    reset_seed: u64,
    mut policy: impl FnMut(&[f32], &mut [f32]) -> Result<()>,
) -> Result<Trajectory> {
    let mut obs = env.reset(reset_seed).to_vec();
    let mut action = vec![0.0f32; env.act_dim()];
    let mut t = Trajectory::default();
    for _ in 0..envs::EPISODE_LEN {
        policy(&obs, &mut action)?;
        let step = env.step(&action)?;
        t.obs.push(obs.clone());
        t.actions.push(action.clone());
        t.rewards.push(step.reward as f32);
        obs.copy_from_slice(step.obs);
        let (terminated, done) = (step.terminated, step.done());
        if done {
            t.terminated = terminated;
            break;
        }
    }
    t.last_obs = obs;
    Ok(t)
}

/// One exploratory episode: actions from N(mean, std^2), clipped to [-1, 1].
fn explore(
    env: &mut dyn envs::Env,
    actor: &mut Actor,
    std: f64,
    rng: &mut impl Rng,
) -> Result<Trajectory> {
    let noise = Normal::new(0.0, std as f32).context("policy std")?;
    episode(env, rng.random(), |obs, action| {
        actor.act_into(obs, action)?;
        for a in action.iter_mut() {
            *a = (*a + noise.sample(rng)).clamp(-1.0, 1.0);
        }
        Ok(())
    })
}

/// A learner in the online loop: it gives its current deterministic policy, gathers one
/// exploratory trajectory into its data, and takes gradient steps on everything gathered.
pub(crate) trait OnlineLearner {
    /// The current deterministic policy.
    fn policy(&mut self) -> Result<Actor>;
    /// One exploratory episode on `env`, added to the learner's data; returns its length.
    fn gather(&mut self, env: &mut dyn envs::Env) -> Result<u64>;
    /// One gradient step on the data gathered so far.
    fn train_step(&mut self) -> Result<()>;
}

/// The appendix D.4 loop on one task: report the deterministic return whenever the number
/// of extra environment steps reaches a `report_at` entry; gather one trajectory; after
/// `warmup_trajectories`, `grad_steps` gradient steps after each.
pub(crate) fn online_loop(
    env_name: EnvName,
    models_dir: &Path,
    task: usize,
    learner: &mut dyn OnlineLearner,
    settings: &FineTuneOnline,
    bar: &ProgressBar,
) -> Result<TaskCurve> {
    let eval_seed = settings.seed.wrapping_add(1_000_003);
    let mut env = envs::make(env_name, models_dir, task)?;
    let mut curve = TaskCurve {
        task,
        returns: Vec::new(),
    };
    let (mut env_steps, mut trajectories) = (0u64, 0usize);
    let budget = settings.report_at.last().copied().unwrap_or(0);
    let mut reports = settings.report_at.iter().peekable();
    loop {
        while let Some(&&at) = reports.peek() {
            if at > env_steps {
                break;
            }
            let mut actor = learner.policy()?;
            let r = mean_return(
                env_name,
                models_dir,
                task,
                &mut actor,
                settings.eval_rollouts,
                eval_seed,
            )?;
            curve.returns.push((env_steps, r));
            reports.next();
        }
        if env_steps >= budget {
            break;
        }
        let steps = learner.gather(env.as_mut())?;
        env_steps += steps;
        bar.inc(steps);
        trajectories += 1;
        if trajectories >= settings.warmup_trajectories {
            for _ in 0..settings.grad_steps {
                learner.train_step()?;
            }
        }
    }
    Ok(curve)
}

/// MACAW in the online loop: the adapted model's networks trained with the MACAW losses on
/// the offline batch plus every online transition.
struct MacawOnline {
    task: usize,
    learner: MultiTaskLearner<Cpu>,
    adapted: MacawModel<Cpu>,
    pool: HostBatch,
    online: TaskBuffer,
    batch_size: usize,
    /// Standard deviation of the exploration noise (the policy's fixed std).
    policy_std: f64,
    /// Discount of the Monte Carlo returns.
    gamma: f64,
    rng: rand::rngs::StdRng,
}

impl OnlineLearner for MacawOnline {
    fn policy(&mut self) -> Result<Actor> {
        Ok(Actor::meta(&MacawModel {
            params: self.learner.params.clone(),
            ..self.adapted.clone()
        }))
    }

    fn gather(&mut self, env: &mut dyn envs::Env) -> Result<u64> {
        let mut actor = self.policy()?;
        let traj = explore(env, &mut actor, self.policy_std, &mut self.rng)?;
        let first = self.online.len();
        self.online.push(&traj, self.gamma)?;
        let rows: Vec<usize> = (first..self.online.len()).collect();
        self.pool.extend(&self.online.gather(&rows))?;
        Ok(rows.len() as u64)
    }

    fn train_step(&mut self) -> Result<()> {
        let idx: Vec<usize> = (0..self.batch_size)
            .map(|_| self.rng.random_range(0..self.pool.len))
            .collect();
        let batch = TaskBatch::<Cpu>::from_host(&[self.pool.select(&idx)], &Default::default())?;
        let (v, p) = self.learner.step_losses(&batch);
        anyhow::ensure!(
            v.is_finite() && p.is_finite(),
            "fine-tuning losses went non-finite on task {} (value {v}, policy {p})",
            self.task
        );
        Ok(())
    }
}

/// The start of every fine-tuning on `task`: the `offline_batch` transitions of its offline
/// buffer the learner starts from, and the generator that drew them, which the run goes on
/// with. MACAW and PEARL+FT call it alike, so both start from the same transitions.
pub(crate) fn offline_start(
    offline: &TaskBuffer,
    task: usize,
    settings: &FineTuneOnline,
) -> Result<(Vec<usize>, rand::rngs::StdRng)> {
    anyhow::ensure!(!offline.is_empty(), "the buffer of task {task} is empty");
    let mut rng = rand::rngs::StdRng::seed_from_u64(settings.seed ^ (task as u64) << 32);
    let initial = offline.uniform_indices(settings.offline_batch, &mut rng);
    Ok((initial, rng))
}

/// Fine-tunes `model` online on one task, starting from its offline buffer.
pub fn fine_tune_task(
    env_name: EnvName,
    models_dir: &Path,
    model: &MacawModel<Cpu>,
    task: usize,
    offline: &TaskBuffer,
    settings: &FineTuneOnline,
    bar: &ProgressBar,
) -> Result<TaskCurve> {
    let device = Default::default();
    let config = model.config().clone();
    let (initial, rng) = offline_start(offline, task, settings)?;
    let initial = offline.gather(&initial);
    let adapted = Adapter::new(model.clone()).adapt_to_plain_model(&initial, &device)?;
    let lrs = FineTuneConfig {
        steps: settings.grad_steps,
        value_lr: config.outer.value_lr,
        policy_lr: config.outer.policy_lr,
    };
    let learner = MultiTaskLearner::for_fine_tuning(
        adapted.layout.clone(),
        adapted.info.config.clone(),
        adapted.params.clone(),
        &lrs,
    );
    let mut online = MacawOnline {
        task,
        learner,
        adapted,
        pool: initial,
        online: TaskBuffer::new(offline.obs_dim, offline.act_dim),
        batch_size: settings.batch_size,
        policy_std: config.loss.policy_std,
        gamma: config.loss.gamma,
        rng,
    };
    online_loop(env_name, models_dir, task, &mut online, settings, bar)
}

/// Runs `fine_tune(task, buffer, bar)` on every task with one progress bar over all
/// environment steps, and returns the curves.
pub(crate) fn over_tasks(
    tasks: &[usize],
    buffers: &[TaskBuffer],
    settings: &FineTuneOnline,
    mut fine_tune: impl FnMut(usize, &TaskBuffer, &ProgressBar) -> Result<TaskCurve>,
) -> Result<Vec<TaskCurve>> {
    let budget = settings.report_at.last().copied().unwrap_or(0);
    let bar = ProgressBar::new(budget * tasks.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} env steps  {per_sec}  eta {eta}  {msg}")
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let mut out = Vec::new();
    for (&task, buf) in tasks.iter().zip(buffers) {
        bar.set_message(format!("task {task}"));
        out.push(fine_tune(task, buf, &bar)?);
    }
    bar.finish_and_clear();
    Ok(out)
}

/// Fine-tunes on every task and returns the curves; shows one progress bar over all
/// environment steps.
pub fn fine_tune_tasks(
    env_name: EnvName,
    models_dir: &Path,
    model: &MacawModel<Cpu>,
    tasks: &[usize],
    buffers: &[TaskBuffer],
    settings: &FineTuneOnline,
) -> Result<Vec<TaskCurve>> {
    over_tasks(tasks, buffers, settings, |task, buf, bar| {
        fine_tune_task(env_name, models_dir, model, task, buf, settings, bar)
    })
}
