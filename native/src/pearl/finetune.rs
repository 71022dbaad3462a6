//! Offline PEARL+FT: the appendix D.4 loop (Table 2) with PEARL in place of MACAW. On one
//! test task: start the online buffer with the same 256 offline transitions MACAW's
//! fine-tuning starts from, then alternate one 200-step trajectory (z drawn from the
//! posterior of a context from the buffer, actions sampled from the tanh-Gaussian policy)
//! and 100 PEARL steps on the buffer (context and batch both from it; every network trains,
//! the encoder included), with no training until 5 online trajectories are in. The reported
//! return is deterministic: z the posterior mean of a context from the buffer, the mean
//! action.

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::AutodiffModule;
use burn::tensor::Tensor;
use indicatif::ProgressBar;
use macaw_core::batch::TaskBuffer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::agent::context_rows;
use super::learner::{PearlConfig, PearlLearner};
use super::train::{sample_batch, PearlBackend};
use crate::data::agent::normals;
use crate::data::nets::{tensor2, to_vec};
use crate::data::sac::squashed_sample;
use crate::envs::{self, EnvName};
use crate::train::finetune::{episode, mean_return, over_tasks, FineTuneOnline, TaskCurve};

/// The transitions `idx` of a buffer as a buffer of their own.
pub fn subset(buf: &TaskBuffer, idx: &[usize]) -> TaskBuffer {
    let (o, a) = (buf.obs_dim, buf.act_dim);
    let mut out = TaskBuffer::new(o, a);
    for &i in idx {
        out.obs.extend_from_slice(&buf.obs[i * o..(i + 1) * o]);
        out.actions
            .extend_from_slice(&buf.actions[i * a..(i + 1) * a]);
        out.rewards.push(buf.rewards[i]);
        out.next_obs
            .extend_from_slice(&buf.next_obs[i * o..(i + 1) * o]);
        out.terminals.push(buf.terminals[i]);
        out.mc_return.push(buf.mc_return[i]);
        out.terminal_obs
            .extend_from_slice(&buf.terminal_obs[i * o..(i + 1) * o]);
        out.terminal_discount.push(buf.terminal_discount[i]);
    }
    out
}

/// Up to `n` transitions of `buf` for a context: all of them when there are no more than
/// `n`, otherwise `n` drawn uniformly.
fn context_indices(buf: &TaskBuffer, n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if buf.len() <= n {
        (0..buf.len()).collect()
    } else {
        buf.uniform_indices(n, rng)
    }
}

/// Fine-tunes the PEARL learner saved in `checkpoint` online on one task, starting from its
/// offline buffer.
pub fn fine_tune_task(
    env_name: EnvName,
    models_dir: &Path,
    checkpoint: &[u8],
    task: usize,
    offline: &TaskBuffer,
    settings: &FineTuneOnline,
    bar: &ProgressBar,
) -> Result<TaskCurve> {
    anyhow::ensure!(!offline.is_empty(), "the buffer of task {task} is empty");
    let device = Default::default();
    let mut learner = PearlLearner::<PearlBackend>::load(checkpoint, &device)
        .context("loading the PEARL checkpoint")?;
    let spec = learner.spec;
    anyhow::ensure!(
        (spec.obs_dim, spec.act_dim) == (env_name.obs_dim(), env_name.act_dim()),
        "the PEARL learner takes observations of {} and actions of {}, {env_name} has {} and {}",
        spec.obs_dim,
        spec.act_dim,
        env_name.obs_dim(),
        env_name.act_dim()
    );
    // The same first draw as MACAW's fine-tuning, so both start from the same transitions.
    let mut std_rng = rand::rngs::StdRng::seed_from_u64(settings.seed ^ (task as u64) << 32);
    let initial = offline.uniform_indices(settings.offline_batch, &mut std_rng);
    let mut pool = subset(offline, &initial);
    let mut rng = ChaCha8Rng::seed_from_u64(std_rng.random());
    let config = PearlConfig {
        tasks_per_step: 1,
        batch_size: settings.batch_size,
        ..learner.config.clone()
    };
    let (od, ad, zd) = (spec.obs_dim, spec.act_dim, config.z_dim);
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
            let agent = learner.agent()?;
            let idx = context_indices(&pool, config.context_size, &mut rng);
            let mut actor = agent.actor(&agent.infer_from(&pool, &idx)?)?;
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
        // One exploratory trajectory with z drawn from the posterior.
        let agent = learner.agent()?;
        let idx = context_indices(&pool, config.context_size, &mut rng);
        let (mean, var) = agent.posterior(&context_rows(&spec, &pool, &idx))?;
        let z: Vec<f32> = mean
            .iter()
            .zip(&var)
            .zip(normals(zd, 1.0, &mut rng))
            .map(|((m, v), e)| m + v.sqrt() * e)
            .collect();
        let policy = learner.policy.valid();
        let traj = episode(env.as_mut(), rng.random(), |obs, action| {
            let input: Vec<f32> = obs.iter().chain(&z).copied().collect();
            let out = policy.forward(tensor2(input, od + zd, &device));
            let eps = tensor2(normals(ad, 1.0, &mut rng), ad, &device);
            let (a, _): (Tensor<_, 2>, _) = squashed_sample(out, eps, ad);
            action.copy_from_slice(&to_vec(a));
            Ok(())
        })?;
        pool.push(&traj, config.gamma)?;
        env_steps += traj.rewards.len() as u64;
        bar.inc(traj.rewards.len() as u64);
        trajectories += 1;
        if trajectories >= settings.warmup_trajectories {
            for _ in 0..settings.grad_steps {
                let batch =
                    sample_batch(&config, &spec, std::slice::from_ref(&pool), false, &mut rng)?;
                let stats = learner.step(&batch, &mut rng)?;
                anyhow::ensure!(
                    stats.is_finite(),
                    "PEARL's fine-tuning losses went non-finite on task {task} ({stats:?})"
                );
            }
        }
    }
    Ok(curve)
}

/// Fine-tunes on every task and returns the curves; one progress bar over all environment
/// steps.
pub fn fine_tune_tasks(
    env_name: EnvName,
    models_dir: &Path,
    checkpoint: &[u8],
    tasks: &[usize],
    buffers: &[TaskBuffer],
    settings: &FineTuneOnline,
) -> Result<Vec<TaskCurve>> {
    over_tasks(tasks, buffers, settings, |task, buf, bar| {
        fine_tune_task(env_name, models_dir, checkpoint, task, buf, settings, bar)
    })
}
