//! Offline PEARL+FT: the appendix D.4 loop (Table 2) with PEARL in place of MACAW. On one
//! test task: start the online buffer with the same 256 offline transitions MACAW's
//! fine-tuning starts from, then alternate one 200-step trajectory (z drawn from the
//! posterior of a context from the buffer, actions sampled from the tanh-Gaussian policy)
//! and 100 PEARL steps on the buffer (context and batch both from it; every network trains,
//! the encoder included), with no training until 5 online trajectories are in. The reported
//! return is deterministic: z the posterior mean of a context from the buffer, the mean
//! action.

use std::path::Path;

use anyhow::{bail, Context, Result};
use burn::tensor::Tensor;
use indicatif::ProgressBar;
use macaw_core::batch::TaskBuffer;
use macaw_core::{Actor, Cpu};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::agent::{context_rows, PearlAgent};
use super::engine::Learner;
use super::learner::PearlConfig;
use super::train::sample_batch;
use crate::data::format::select_buffer;
use crate::envs::{self, EnvName};
use crate::rl::agent::normals;
use crate::rl::nets::{tensor2, to_vec, Mlp};
use crate::rl::sac::squashed_sample;
use crate::train::finetune::{
    episode, offline_start, online_loop, over_tasks, FineTuneOnline, OnlineLearner, Procedure,
    TaskCurve,
};

/// Up to `n` transitions of `buf` for a context: all of them when there are no more than
/// `n`, otherwise `n` drawn uniformly.
fn context_indices(buf: &TaskBuffer, n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if buf.len() <= n {
        (0..buf.len()).collect()
    } else {
        buf.uniform_indices(n, rng)
    }
}

/// PEARL in the online loop: the learner, the task's buffer (offline start plus every online
/// trajectory) and the generator of contexts, z, actions and batches.
struct PearlOnline {
    task: usize,
    learner: Learner,
    /// The learner's configuration for one task per step.
    config: PearlConfig,
    pool: TaskBuffer,
    rng: ChaCha8Rng,
}

impl PearlOnline {
    /// The posterior of z given a context from the buffer.
    fn posterior(&mut self, agent: &PearlAgent) -> Result<(Vec<f32>, Vec<f32>)> {
        let idx = context_indices(&self.pool, self.config.context_size, &mut self.rng);
        agent.posterior(&context_rows(&self.learner.spec(), &self.pool, &idx))
    }
}

impl OnlineLearner for PearlOnline {
    /// The policy at the posterior mean of a context from the buffer.
    fn policy(&mut self) -> Result<Actor> {
        let agent = self.learner.agent()?;
        let (mean, _) = self.posterior(&agent)?;
        agent.actor(&mean)
    }

    /// One trajectory with z drawn from the posterior and actions from the policy.
    fn gather(&mut self, env: &mut dyn envs::Env) -> Result<u64> {
        let agent = self.learner.agent()?;
        let (mean, var) = self.posterior(&agent)?;
        let spec = self.learner.spec();
        let (od, ad, zd) = (spec.obs_dim, spec.act_dim, mean.len());
        let z: Vec<f32> = mean
            .iter()
            .zip(&var)
            .zip(normals(zd, 1.0, &mut self.rng))
            .map(|((m, v), e)| m + v.sqrt() * e)
            .collect();
        let device = Default::default();
        let policy = Mlp::<Cpu>::from_host_layers(&self.learner.policy_layers(), &device);
        let rng = &mut self.rng;
        let traj = episode(env, rng.random(), |obs, action| {
            let input: Vec<f32> = obs.iter().chain(&z).copied().collect();
            let out = policy.forward(tensor2(input, od + zd, &device));
            let eps = tensor2(normals(ad, 1.0, rng), ad, &device);
            let (a, _): (Tensor<_, 2>, _) = squashed_sample(out, eps, ad);
            action.copy_from_slice(&to_vec(a));
            Ok(())
        })?;
        self.pool.push(&traj, self.config.gamma)?;
        Ok(traj.rewards.len() as u64)
    }

    fn train_step(&mut self) -> Result<()> {
        let spec = self.learner.spec();
        let pool = std::slice::from_ref(&self.pool);
        let batch = sample_batch(&self.config, &spec, pool, false, &mut self.rng)?;
        let stats = self.learner.step(&batch, &mut self.rng)?;
        anyhow::ensure!(
            stats.is_finite(),
            "PEARL's fine-tuning losses went non-finite on task {} ({stats:?})",
            self.task
        );
        Ok(())
    }
}

/// Refuses the settings of [`FineTuneOnline`] that only MACAW's fine-tuning has, naming the
/// first one set: PEARL+FT has one procedure (the appendix's loop above) and no ablation.
/// `grad_steps`, `warmup_trajectories`, `batch_size`, `offline_batch`, `eval_rollouts`,
/// `report_at` and `seed` apply to both.
pub fn check_settings(settings: &FineTuneOnline) -> Result<()> {
    if settings.procedure != Procedure::Appendix {
        bail!(
            "PEARL+FT does not support the setting `procedure` ({:?}, --procedure): it has one \
             procedure, the appendix's",
            settings.procedure
        );
    }
    let ab = &settings.ablation;
    for (name, flag, set) in [
        ("ablation.value_lr", "--value-lr", ab.value_lr.is_some()),
        ("ablation.policy_lr", "--policy-lr", ab.policy_lr.is_some()),
        (
            "ablation.policy_steps",
            "--policy-steps",
            ab.policy_steps.is_some(),
        ),
        (
            "ablation.offline_in_pool",
            "--offline-in-pool",
            ab.offline_in_pool.is_some(),
        ),
    ] {
        if set {
            bail!(
                "PEARL+FT does not support the setting `{name}` ({flag}): it ablates MACAW's \
                 fine-tuning only"
            );
        }
    }
    Ok(())
}

/// Fine-tunes the PEARL learner saved in `checkpoint` online on one task, starting from its
/// offline buffer. Settings PEARL+FT does not have are an error ([`check_settings`]).
pub fn fine_tune_task(
    env_name: EnvName,
    models_dir: &Path,
    checkpoint: &[u8],
    task: usize,
    offline: &TaskBuffer,
    settings: &FineTuneOnline,
    bar: &ProgressBar,
) -> Result<TaskCurve> {
    check_settings(settings)?;
    let (initial, mut std_rng) = offline_start(offline, task, settings)?;
    let learner = Learner::load(checkpoint).context("loading the PEARL checkpoint")?;
    let spec = learner.spec();
    anyhow::ensure!(
        (spec.obs_dim, spec.act_dim) == (env_name.obs_dim(), env_name.act_dim()),
        "the PEARL learner takes observations of {} and actions of {}, {env_name} has {} and {}",
        spec.obs_dim,
        spec.act_dim,
        env_name.obs_dim(),
        env_name.act_dim()
    );
    let config = PearlConfig {
        tasks_per_step: 1,
        batch_size: settings.batch_size,
        ..learner.config().clone()
    };
    let mut online = PearlOnline {
        task,
        learner,
        config,
        pool: select_buffer(offline, &initial),
        rng: ChaCha8Rng::seed_from_u64(std_rng.random()),
    };
    online_loop(env_name, models_dir, task, &mut online, settings, bar)
}

/// Fine-tunes on every task and returns the curves; one progress bar over all environment
/// steps. Settings PEARL+FT does not have are an error ([`check_settings`]).
pub fn fine_tune_tasks(
    env_name: EnvName,
    models_dir: &Path,
    checkpoint: &[u8],
    tasks: &[usize],
    buffers: &[TaskBuffer],
    settings: &FineTuneOnline,
) -> Result<Vec<TaskCurve>> {
    check_settings(settings)?;
    over_tasks(tasks, buffers, settings, |task, buf, bar| {
        fine_tune_task(env_name, models_dir, checkpoint, task, buf, settings, bar)
    })
}
