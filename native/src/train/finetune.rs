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
    anyhow::ensure!(!offline.is_empty(), "the buffer of task {task} is empty");
    let device = Default::default();
    let config = model.config().clone();
    let mut rng = rand::rngs::StdRng::seed_from_u64(settings.seed ^ (task as u64) << 32);
    let initial = offline.gather(&offline.uniform_indices(settings.offline_batch, &mut rng));
    let adapted = Adapter::new(model.clone()).adapt_to_plain_model(&initial, &device)?;
    let lrs = FineTuneConfig {
        steps: settings.grad_steps,
        value_lr: config.outer.value_lr,
        policy_lr: config.outer.policy_lr,
    };
    let mut learner = MultiTaskLearner::for_fine_tuning(
        adapted.layout.clone(),
        adapted.info.config.clone(),
        adapted.params.clone(),
        &lrs,
    );
    let actor_of = |learner: &MultiTaskLearner<Cpu>| {
        Actor::meta(&MacawModel {
            params: learner.params.clone(),
            ..adapted.clone()
        })
    };
    let eval_seed = settings.seed.wrapping_add(1_000_003);
    let mut pool: HostBatch = initial.clone();
    let mut online = TaskBuffer::new(offline.obs_dim, offline.act_dim);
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
            let mut actor = actor_of(&learner);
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
        let mut actor = actor_of(&learner);
        let traj = explore(env.as_mut(), &mut actor, config.loss.policy_std, &mut rng)?;
        let first = online.len();
        online.push(&traj, config.loss.gamma)?;
        let rows: Vec<usize> = (first..online.len()).collect();
        pool.extend(&online.gather(&rows))?;
        env_steps += rows.len() as u64;
        bar.inc(rows.len() as u64);
        trajectories += 1;
        if trajectories >= settings.warmup_trajectories {
            for _ in 0..settings.grad_steps {
                let idx: Vec<usize> = (0..settings.batch_size)
                    .map(|_| rng.random_range(0..pool.len))
                    .collect();
                let batch = TaskBatch::<Cpu>::from_host(&[pool.select(&idx)], &device)?;
                let (v, p) = learner.step_losses(&batch);
                anyhow::ensure!(
                    v.is_finite() && p.is_finite(),
                    "fine-tuning losses went non-finite on task {task} (value {v}, policy {p})"
                );
            }
        }
    }
    Ok(curve)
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
