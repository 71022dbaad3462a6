//! Online fine-tuning after offline adaptation (Table 2), in two procedures
//! ([`Procedure`]):
//!
//! - `appendix` (the paper's appendix D.4): adapt on 256 offline transitions of the test
//!   task, then alternate one 200-step trajectory of the current policy (Gaussian with the
//!   policy's fixed std) and 100 gradient steps of the MACAW losses (MC value regression,
//!   AWR with advantages from the current value function) on everything gathered so far,
//!   the offline batch included; no training until 5 online trajectories are in. Learning
//!   rates and batch size are those of the outer loop (value 1e-5, policy 1e-4, 256).
//! - `authors` (what the authors' code runs, `eval_macaw(ft='online')`): the same offline
//!   adaptation, then Adam 1e-5 for the value function and for the policy; per round one
//!   exploratory trajectory, then, once more than 25 rounds are done (27 trajectories in),
//!   100 value steps followed by 200 policy steps, each on a fresh uniform batch of 256.
//!   Their replay buffer is built from the 256 offline transitions but its counters are
//!   reset (`_stored_steps = 0`, `_write_location = 0`), so it samples only online
//!   transitions: here the online pool likewise starts empty.
//!
//! Both report the deterministic return (mean action) at the chosen numbers of extra
//! environment steps.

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
use crate::envs::{self, EnvName, MujocoEnv};

/// Which online fine-tuning MACAW runs (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Procedure {
    /// The paper's appendix D.4: outer-loop learning rates, 100 steps per trajectory after
    /// 5 trajectories, offline batch in the pool.
    #[default]
    Appendix,
    /// The authors' code: Adam 1e-5 for both networks, 100 value then 200 policy steps per
    /// trajectory after 25 rounds of burn-in, only online transitions sampled.
    Authors,
}

/// The authors' fine-tuning learning rate, for the value function and the policy.
pub const AUTHORS_LR: f64 = 1e-5;
/// Rounds of the authors' burn-in: updates start in the round whose index exceeds it.
pub const AUTHORS_BURN_IN: usize = 25;

impl Procedure {
    /// Settings of this procedure that differ from [`FineTuneOnline::default`]'s
    /// (`grad_steps` is the number of value steps; the authors' policy takes twice as many).
    pub fn settings(self, base: FineTuneOnline) -> FineTuneOnline {
        match self {
            Procedure::Appendix => FineTuneOnline {
                procedure: self,
                ..base
            },
            Procedure::Authors => FineTuneOnline {
                procedure: self,
                grad_steps: 100,
                // Round i (from 0) gathers trajectory i + 1 and updates when i > 25.
                warmup_trajectories: AUTHORS_BURN_IN + 2,
                batch_size: 256,
                ..base
            },
        }
    }
}

/// Settings of online fine-tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FineTuneOnline {
    /// The procedure (appendix or authors').
    #[serde(default)]
    pub procedure: Procedure,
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
    /// Settings of the procedure replaced one at a time, to find which difference between
    /// the two procedures matters (MACAW only; none by default).
    #[serde(default)]
    pub ablation: Ablation,
}

/// Overrides of a procedure's settings; `None` keeps the procedure's own.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Ablation {
    /// The value function's learning rate (appendix: the outer loop's; authors': 1e-5).
    pub value_lr: Option<f64>,
    /// The policy's learning rate (appendix: the outer loop's; authors': 1e-5).
    pub policy_lr: Option<f64>,
    /// Policy steps per round of the authors' procedure (its own: twice the value steps).
    pub policy_steps: Option<usize>,
    /// Whether the steps also sample the offline batch (appendix: yes; authors': no).
    pub offline_in_pool: Option<bool>,
}

impl Default for FineTuneOnline {
    fn default() -> Self {
        Self {
            procedure: Procedure::Appendix,
            report_at: vec![0, 20_000],
            grad_steps: 100,
            warmup_trajectories: 5,
            batch_size: 256,
            offline_batch: 256,
            eval_rollouts: 10,
            seed: 0,
            ablation: Ablation::default(),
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
    env: MujocoEnv,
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
    /// The updates after one gathered trajectory: `steps` gradient steps unless the learner
    /// says otherwise.
    fn train_round(&mut self, steps: usize) -> Result<()> {
        for _ in 0..steps {
            self.train_step()?;
        }
        Ok(())
    }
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
    let mujoco = env_name.mujoco()?;
    let mut env = envs::make(mujoco, models_dir, task)?;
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
                mujoco,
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
            learner.train_round(settings.grad_steps)?;
        }
    }
    Ok(curve)
}

/// MACAW in the online loop: the adapted model's networks trained with the MACAW losses on
/// the offline batch plus every online transition.
struct MacawOnline {
    task: usize,
    /// Appendix: the learner of both networks; authors': the value function's (the
    /// policy's learning rate 0).
    learner: MultiTaskLearner<Cpu>,
    /// Authors': the policy's learner (the value function's learning rate 0); the two hand
    /// the parameters to each other after their steps.
    policy_learner: Option<MultiTaskLearner<Cpu>>,
    adapted: MacawModel<Cpu>,
    pool: HostBatch,
    online: TaskBuffer,
    batch_size: usize,
    /// Authors': policy steps per round (twice the value steps unless ablated).
    policy_steps: Option<usize>,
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
        let batch = self.sample()?;
        let (v, p) = self.learner.step_losses(&batch);
        self.check(v, p)
    }

    fn train_round(&mut self, steps: usize) -> Result<()> {
        // Appendix: `steps` steps of both networks. Authors': `steps` value steps, then
        // twice as many policy steps (or the ablation's number).
        for _ in 0..steps {
            self.train_step()?;
        }
        let Some(mut policy) = self.policy_learner.take() else {
            return Ok(());
        };
        policy.set_params(self.learner.params.clone());
        let policy_steps = self.policy_steps.unwrap_or(2 * steps);
        let result = (0..policy_steps).try_for_each(|_| {
            let batch = self.sample()?;
            let (v, p) = policy.step_losses(&batch);
            self.check(v, p)
        });
        self.learner.set_params(policy.params.clone());
        self.policy_learner = Some(policy);
        result
    }
}

impl MacawOnline {
    /// A uniform batch of `batch_size` transitions of the pool.
    fn sample(&mut self) -> Result<TaskBatch<Cpu>> {
        anyhow::ensure!(self.pool.len > 0, "task {}: nothing to train on", self.task);
        let idx: Vec<usize> = (0..self.batch_size)
            .map(|_| self.rng.random_range(0..self.pool.len))
            .collect();
        Ok(TaskBatch::<Cpu>::from_host(
            &[self.pool.select(&idx)],
            &Default::default(),
        )?)
    }

    fn check(&self, v: f64, p: f64) -> Result<()> {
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
    let learner_with = |value_lr: f64, policy_lr: f64| {
        let lrs = FineTuneConfig {
            steps: settings.grad_steps,
            value_lr,
            policy_lr,
        };
        MultiTaskLearner::for_fine_tuning(
            adapted.layout.clone(),
            adapted.info.config.clone(),
            adapted.params.clone(),
            &lrs,
        )
    };
    let ablation = &settings.ablation;
    let (value_lr, policy_lr, offline_in_pool) = match settings.procedure {
        Procedure::Appendix => (config.outer.value_lr, config.outer.policy_lr, true),
        Procedure::Authors => (AUTHORS_LR, AUTHORS_LR, false),
    };
    let value_lr = ablation.value_lr.unwrap_or(value_lr);
    let policy_lr = ablation.policy_lr.unwrap_or(policy_lr);
    let pool = if ablation.offline_in_pool.unwrap_or(offline_in_pool) {
        initial
    } else {
        initial.select(&[])
    };
    let (learner, policy_learner) = match settings.procedure {
        Procedure::Appendix => (learner_with(value_lr, policy_lr), None),
        Procedure::Authors => (
            learner_with(value_lr, 0.0),
            Some(learner_with(0.0, policy_lr)),
        ),
    };
    let mut online = MacawOnline {
        task,
        learner,
        policy_learner,
        adapted,
        pool,
        online: TaskBuffer::new(offline.obs_dim, offline.act_dim),
        batch_size: settings.batch_size,
        policy_steps: ablation.policy_steps,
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
