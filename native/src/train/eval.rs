//! The evaluation protocol of the authors' code: per test task, draw 256 transitions
//! uniformly from the task's offline buffer, take one value and one policy step with the
//! learned step sizes, roll the adapted policy out deterministically (mean action) for one
//! episode; report the mean return over test tasks, and the unadapted policy's beside it.

use std::path::Path;

use anyhow::{Context, Result};
use macaw_core::batch::TaskBuffer;
use macaw_core::{Actor, Adapter, Cpu};
use rand::SeedableRng;

use crate::envs::{self, EnvName};
use crate::record::{Recorder, Rollout};

/// Returns of one evaluation.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalResult {
    /// Mean return of the adapted policy over the tasks.
    pub adapted: f64,
    /// Mean return of the unadapted meta-policy.
    pub unadapted: f64,
    /// Adapted return per task.
    pub adapted_per_task: Vec<f64>,
    /// Unadapted return per task.
    pub unadapted_per_task: Vec<f64>,
}

/// One deterministic episode of `actor` on `task`: its return and, when `record` names the
/// policy, the recorded rollout (qpos/qvel per step, actions, rewards) for the demos.
pub fn rollout(
    env_name: EnvName,
    models_dir: &Path,
    task: usize,
    actor: &mut Actor,
    seed: u64,
    record: Option<&str>,
) -> Result<(f64, Option<Rollout>)> {
    let mut env = envs::make(env_name, models_dir, task)
        .with_context(|| format!("making {env_name} task {task}"))?;
    let mut obs = env.reset(seed).to_vec();
    let mut action = vec![0.0f32; env.act_dim()];
    let mut ret = 0.0;
    let mut recorder = record.map(|_| Recorder::for_episode(env.as_ref()));
    if let Some(r) = recorder.as_mut() {
        r.start(env.as_ref());
    }
    for _ in 0..envs::EPISODE_LEN {
        actor.act_into(&obs, &mut action)?;
        for a in action.iter_mut() {
            *a = a.clamp(-1.0, 1.0);
        }
        let step = env.step(&action)?;
        let (reward, terminated, done) = (step.reward, step.terminated, step.done());
        obs.copy_from_slice(step.obs);
        ret += reward;
        if let Some(r) = recorder.as_mut() {
            r.record(env.as_ref(), &action, reward, terminated);
        }
        if done {
            break;
        }
    }
    let recorded = recorder
        .zip(record)
        .map(|(r, name)| r.finish(env.as_ref(), seed, name));
    Ok((ret, recorded))
}

/// Evaluates a model on `tasks` (index into `buffers` by position) with the facts' protocol.
pub fn evaluate(
    env: EnvName,
    models_dir: &Path,
    adapter: &Adapter<Cpu>,
    tasks: &[usize],
    buffers: &[TaskBuffer],
    batch_size: usize,
    seed: u64,
) -> Result<EvalResult> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let device = Default::default();
    let mut meta = adapter.meta_actor();
    let mut out = EvalResult::default();
    for (&task, buf) in tasks.iter().zip(buffers) {
        let batch = buf.gather(&buf.uniform_indices(batch_size, &mut rng));
        let mut actor = adapter.adapt(&batch, &device)?;
        out.adapted_per_task
            .push(rollout(env, models_dir, task, &mut actor, seed, None)?.0);
        out.unadapted_per_task
            .push(rollout(env, models_dir, task, &mut meta, seed, None)?.0);
    }
    let n = tasks.len().max(1) as f64;
    out.adapted = out.adapted_per_task.iter().sum::<f64>() / n;
    out.unadapted = out.unadapted_per_task.iter().sum::<f64>() / n;
    Ok(out)
}
