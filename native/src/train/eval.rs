//! The evaluation protocol of the authors' code: per test task, draw 256 transitions
//! uniformly from the task's offline buffer, adapt (MACAW: one value and one policy step with
//! the learned step sizes; the multi-task baseline: 20 fine-tuning steps), roll the adapted
//! policy out deterministically (mean action) for one episode; report the mean return over
//! test tasks, and the unadapted policy's beside it.

use std::path::Path;

use anyhow::{Context, Result};
use macaw_core::baseline::{fine_tune, with_task_one_hot, FineTuneConfig};
use macaw_core::batch::TaskBuffer;
use macaw_core::{Actor, Adapter, Cpu, MacawModel};
use rand::SeedableRng;

use crate::envs::{self, EnvName, Family, MujocoEnv};
use crate::record::{Recorder, Rollout};

/// Returns of one evaluation.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalResult {
    /// Mean return of the adapted policy over the tasks (and rollouts).
    pub adapted: f64,
    /// Mean return of the unadapted meta-policy.
    pub unadapted: f64,
    /// Adapted return per task (mean over its rollouts).
    pub adapted_per_task: Vec<f64>,
    /// Unadapted return per task (mean over its rollouts).
    pub unadapted_per_task: Vec<f64>,
    /// Meta-World: success rate of the adapted policy over the tasks (and rollouts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapted_success: Option<f64>,
    /// Meta-World: success rate of the unadapted policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unadapted_success: Option<f64>,
    /// Meta-World: adapted success rate per task.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub adapted_success_per_task: Vec<f64>,
    /// Meta-World: unadapted success rate per task.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unadapted_success_per_task: Vec<f64>,
}

/// A trained model that turns a task's offline batch into a policy.
pub trait Adaptable {
    /// The policy before adaptation.
    fn unadapted(&self) -> Result<Actor>;
    /// The policy adapted on the transitions `idx` of one task's buffer.
    fn adapted(&self, buf: &TaskBuffer, idx: &[usize]) -> Result<Actor>;
}

/// MACAW: the inner loop with the learned step sizes.
pub struct MacawPolicy(pub Adapter<Cpu>);

impl Adaptable for MacawPolicy {
    fn unadapted(&self) -> Result<Actor> {
        Ok(self.0.meta_actor())
    }
    fn adapted(&self, buf: &TaskBuffer, idx: &[usize]) -> Result<Actor> {
        Ok(self.0.adapt(&buf.gather(idx))?)
    }
}

/// The multi-task baseline: the task part of the observation is zero, the networks are
/// fine-tuned on the batch.
pub struct MultiTaskPolicy {
    /// Trained multi-task model (`info.task_one_hot` > 0).
    pub model: MacawModel<Cpu>,
    /// Fine-tuning settings.
    pub fine_tune: FineTuneConfig,
}

impl Adaptable for MultiTaskPolicy {
    fn unadapted(&self) -> Result<Actor> {
        Ok(Actor::meta(&self.model).without_trailing_inputs(self.model.info.task_one_hot)?)
    }
    fn adapted(&self, buf: &TaskBuffer, idx: &[usize]) -> Result<Actor> {
        let m = &self.model;
        let padded = with_task_one_hot(&buf.gather(idx), None, m.info.task_one_hot);
        let params = fine_tune(
            &m.layout,
            m.config(),
            &m.params,
            &padded,
            &self.fine_tune,
            &Default::default(),
        )?;
        let tuned = MacawModel {
            params,
            ..m.clone()
        };
        Ok(Actor::meta(&tuned).without_trailing_inputs(m.info.task_one_hot)?)
    }
}

/// The right [`Adaptable`] for a model: fine-tuning for a multi-task model, MACAW's inner
/// loop otherwise.
pub fn adaptable(model: MacawModel<Cpu>, fine_tune: &FineTuneConfig) -> Box<dyn Adaptable> {
    if model.info.task_one_hot > 0 {
        Box::new(MultiTaskPolicy {
            model,
            fine_tune: fine_tune.clone(),
        })
    } else {
        Box::new(MacawPolicy(Adapter::new(model)))
    }
}

/// One deterministic episode of `actor` on `task`: its return and, when `record` names the
/// policy, the recorded rollout (qpos/qvel per step, actions, rewards) for the demos.
pub fn rollout(
    env_name: MujocoEnv,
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

/// How many rollouts, and whether to keep the first of each task.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Transitions per adaptation batch (256 in the protocol).
    pub batch_size: usize,
    /// Rollouts per task, each with a fresh batch and reset seed (1 in the protocol).
    pub rollouts: usize,
    /// Seed of the batch draws and resets.
    pub seed: u64,
    /// Keep the first adapted and unadapted rollout of every task.
    pub record: bool,
}

/// The recorded first rollouts of one task.
#[derive(Clone, Debug)]
pub struct TaskRecording {
    /// Task id.
    pub task: usize,
    /// Adapted policy's rollout.
    pub adapted: Rollout,
    /// Unadapted policy's rollout.
    pub unadapted: Rollout,
}

/// Evaluates a model on `tasks` with adaptation data from `buffers` (index by position):
/// the facts' protocol, repeated `rollouts` times per task.
pub fn evaluate_with(
    env: EnvName,
    models_dir: &Path,
    policy: &dyn Adaptable,
    tasks: &[usize],
    buffers: &[TaskBuffer],
    opts: EvalOptions,
) -> Result<(EvalResult, Vec<TaskRecording>)> {
    anyhow::ensure!(
        tasks.len() == buffers.len(),
        "{} tasks but {} buffers",
        tasks.len(),
        buffers.len()
    );
    anyhow::ensure!(opts.rollouts > 0, "at least one rollout per task");
    let env = match env.family() {
        Family::Mujoco(m) => m,
        Family::MetaWorld => {
            anyhow::ensure!(!opts.record, "recording rollouts needs a MuJoCo family");
            return Ok((
                evaluate_metaworld(policy, tasks, buffers, opts)?,
                Vec::new(),
            ));
        }
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed);
    let mut meta = policy.unadapted()?;
    let mut out = EvalResult::default();
    let mut recordings = Vec::new();
    for (&task, buf) in tasks.iter().zip(buffers) {
        anyhow::ensure!(!buf.is_empty(), "the buffer of task {task} is empty");
        let (mut adapted_sum, mut unadapted_sum) = (0.0, 0.0);
        for r in 0..opts.rollouts {
            let idx = buf.uniform_indices(opts.batch_size, &mut rng);
            let mut actor = policy
                .adapted(buf, &idx)
                .with_context(|| format!("adapting on task {task}"))?;
            let seed = opts.seed.wrapping_add(r as u64);
            let keep = opts.record && r == 0;
            let (a, ra) = rollout(
                env,
                models_dir,
                task,
                &mut actor,
                seed,
                keep.then_some("adapted"),
            )?;
            let (u, ru) = rollout(
                env,
                models_dir,
                task,
                &mut meta,
                seed,
                keep.then_some("unadapted"),
            )?;
            adapted_sum += a;
            unadapted_sum += u;
            if let (Some(adapted), Some(unadapted)) = (ra, ru) {
                recordings.push(TaskRecording {
                    task,
                    adapted,
                    unadapted,
                });
            }
        }
        let n = opts.rollouts as f64;
        out.adapted_per_task.push(adapted_sum / n);
        out.unadapted_per_task.push(unadapted_sum / n);
    }
    let n = tasks.len().max(1) as f64;
    out.adapted = out.adapted_per_task.iter().sum::<f64>() / n;
    out.unadapted = out.unadapted_per_task.iter().sum::<f64>() / n;
    Ok((out, recordings))
}

/// The protocol on Meta-World: the same draws of adaptation batches as [`evaluate_with`],
/// and the rollouts of all tasks stepped together on a pool of workers (one slot per task).
/// Rollout `r` uses the setup `49 - r mod 50` of each class (the default buffers hold
/// setups from 0 up) and reset seed `seed + r`; an episode succeeds when the task's success
/// test holds at some step.
fn evaluate_metaworld(
    policy: &dyn Adaptable,
    tasks: &[usize],
    buffers: &[TaskBuffer],
    opts: EvalOptions,
) -> Result<EvalResult> {
    use crate::envs::metaworld::evaluation::evaluation_round;
    use crate::envs::metaworld::{MetaWorld, PoolConfig};
    let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed);
    // The draws in the order of evaluate_with: task by task, rollout by rollout.
    let mut draws = Vec::with_capacity(tasks.len());
    for (&task, buf) in tasks.iter().zip(buffers) {
        anyhow::ensure!(!buf.is_empty(), "the buffer of task {task} is empty");
        draws.push(
            (0..opts.rollouts)
                .map(|_| buf.uniform_indices(opts.batch_size, &mut rng))
                .collect::<Vec<_>>(),
        );
    }
    let mut pool = MetaWorld::start(&PoolConfig::new(tasks.len()))?;
    let n = tasks.len();
    // Indexed [kind][task]: kind 0 the adapted policy, 1 the unadapted one.
    let (mut returns, mut successes) = (
        [vec![0.0f64; n], vec![0.0f64; n]],
        [vec![0.0f64; n], vec![0.0f64; n]],
    );
    // By rollout, then task.
    let rounds: Vec<Vec<&Vec<usize>>> = (0..opts.rollouts)
        .map(|r| draws.iter().map(|d| &d[r]).collect())
        .collect();
    for (r, round) in rounds.iter().enumerate() {
        for (kind, adapted) in [(0, true), (1, false)] {
            let mut actors = Vec::with_capacity(n);
            for (i, &task) in tasks.iter().enumerate() {
                actors.push(if adapted {
                    policy
                        .adapted(&buffers[i], round[i])
                        .with_context(|| format!("adapting on task {task}"))?
                } else {
                    policy.unadapted()?
                });
            }
            let seed = opts.seed.wrapping_add(r as u64);
            let succeeded = evaluation_round(
                &mut pool,
                tasks,
                r,
                seed,
                &mut returns[kind],
                |i, obs, a| actors[i].act_into(obs, a).map_err(anyhow::Error::from),
            )?;
            for i in 0..n {
                successes[kind][i] += f64::from(u8::from(succeeded[i]));
            }
        }
    }
    pool.close()?;
    let per_task = |v: &[Vec<f64>; 2], kind: usize| -> Vec<f64> {
        v[kind].iter().map(|x| x / opts.rollouts as f64).collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (ad, un) = (per_task(&returns, 0), per_task(&returns, 1));
    let (ads, uns) = (per_task(&successes, 0), per_task(&successes, 1));
    Ok(EvalResult {
        adapted: mean(&ad),
        unadapted: mean(&un),
        adapted_per_task: ad,
        unadapted_per_task: un,
        adapted_success: Some(mean(&ads)),
        unadapted_success: Some(mean(&uns)),
        adapted_success_per_task: ads,
        unadapted_success_per_task: uns,
    })
}

/// The protocol as meta-training uses it: one rollout per task, nothing recorded.
pub fn evaluate(
    env: EnvName,
    models_dir: &Path,
    policy: &dyn Adaptable,
    tasks: &[usize],
    buffers: &[TaskBuffer],
    batch_size: usize,
    seed: u64,
) -> Result<EvalResult> {
    let opts = EvalOptions {
        batch_size,
        rollouts: 1,
        seed,
        record: false,
    };
    Ok(evaluate_with(env, models_dir, policy, tasks, buffers, opts)?.0)
}
