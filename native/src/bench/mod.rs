//! `native bench-envs`: environment steps per second for each family.
//!
//! For each family (Cheetah-Vel, Ant-Dir, Walker-Params) on the same model file:
//! - `bare`: bare MuJoCo physics, per environment step the action written to `ctrl` and
//!   `frame_skip` calls of `mj_step`, nothing else;
//! - `single`: one environment, `Env::step` (physics + reward + observation + checks);
//! - `batched`: one environment per task in a [`BatchEnv`] over `threads` workers, counted
//!   as environment steps per second over all environments.
//!
//! Each measurement is repeated (`--repeat`, default 3) and the best rate kept.
//! All three use the same pool of pre-drawn uniform random actions in [-1, 1] and reset every
//! 200 steps, ignoring termination, so they simulate the same kind of motion and the ratios
//! compare like with like.
//!
//! [`pool`] holds the batch: the environments spread over a fixed set of spinning worker
//! threads. [`agents`] is the other benchmark, `native bench-agents`: gradient updates per
//! second of the RL agents.

pub mod agents;
pub mod pool;

use std::path::Path;
use std::time::Instant;

use mujoco_rs::prelude::MjData;
use rand::Rng;
use serde::Serialize;

use self::pool::{BatchEnv, BatchStep};
use crate::envs::{self, EnvError, MujocoEnv, EPISODE_LEN};
use crate::mujoco;

/// The families the benchmark runs (Cheetah-Dir and -OOD share Cheetah-Vel's model and
/// code path).
pub const FAMILIES: [MujocoEnv; 3] = [
    MujocoEnv::CheetahVel,
    MujocoEnv::AntDir,
    MujocoEnv::WalkerParams,
];

const ACTION_POOL: usize = 4096;

/// One family's result of `bench-envs` (a row of its table and JSON output).
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    /// Family name, as on the command line.
    pub env: String,
    /// Physics steps per environment step.
    pub frame_skip: usize,
    /// Environment steps per second of bare physics (ctrl + frame_skip x mj_step).
    pub bare_physics: f64,
    /// Environment steps per second of one environment.
    pub single_env: f64,
    /// Environment steps per second over all environments of the batch.
    pub batched: f64,
    /// Environments in the batch (one per task).
    pub batch_envs: usize,
    /// Threads that stepped the batch, the calling one included.
    pub threads: usize,
    /// single_env / bare_physics (target >= 0.9).
    pub single_vs_bare: f64,
    /// batched / single_env (target >= 1.8 on 2 cores).
    pub batched_vs_single: f64,
}

fn action_pool(act_dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = envs::rng(seed);
    (0..ACTION_POOL * act_dim)
        .map(|_| rng.random_range(-1.0f32..=1.0))
        .collect()
}

/// Runs `body(step_index)` in rounds of one episode until `seconds` have passed; returns
/// steps per second.
fn timed(seconds: f64, mut episode: impl FnMut(usize)) -> f64 {
    let start = Instant::now();
    let mut steps = 0usize;
    let mut round = 0usize;
    while start.elapsed().as_secs_f64() < seconds || round == 0 {
        episode(round);
        steps += EPISODE_LEN;
        round += 1;
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

/// Benchmarks one family: `repeat` rounds of the three measurements, keeping the best
/// rate of each (the machine is shared; the best of a few rounds is the least disturbed).
pub fn bench_family(
    name: MujocoEnv,
    models_dir: &Path,
    seconds: f64,
    threads: Option<usize>,
    repeat: usize,
) -> Result<BenchRow, EnvError> {
    let mut best: Option<BenchRow> = None;
    for _ in 0..repeat.max(1) {
        let r = bench_once(name, models_dir, seconds, threads)?;
        best = Some(match best {
            None => r,
            Some(b) => BenchRow {
                bare_physics: b.bare_physics.max(r.bare_physics),
                single_env: b.single_env.max(r.single_env),
                batched: b.batched.max(r.batched),
                ..b
            },
        });
    }
    let mut b = best.expect("at least one round");
    b.single_vs_bare = b.single_env / b.bare_physics;
    b.batched_vs_single = b.batched / b.single_env;
    Ok(b)
}

fn bench_once(
    name: MujocoEnv,
    models_dir: &Path,
    seconds: f64,
    threads: Option<usize>,
) -> Result<BenchRow, EnvError> {
    let model = mujoco::load_model(&models_dir.join(name.model_file()))?;
    let act_dim = name.act_dim();
    let actions = action_pool(act_dim, 7);
    let frame_skip = name.frame_skip();
    let pick = |i: usize| {
        let k = i % ACTION_POOL;
        &actions[k * act_dim..(k + 1) * act_dim]
    };

    // Every measurement cycles through the tasks, one per episode, so that Walker-Params
    // (whose tasks change the physics) is timed on the same mix of models everywhere.
    let tasks = name.num_tasks();
    let task_models = (0..tasks)
        .map(|t| {
            Ok(envs::make_from_model(name, model.clone(), t)?
                .model()
                .clone())
        })
        .collect::<Result<Vec<_>, EnvError>>()?;

    // Bare physics.
    let bare = {
        let mut datas: Vec<_> = task_models.iter().map(MjData::new).collect();
        timed(seconds, |round| {
            let data = &mut datas[round % tasks];
            data.reset();
            for t in 0..EPISODE_LEN {
                let a = pick(round * EPISODE_LEN + t);
                for (c, &x) in data.ctrl_mut().iter_mut().zip(a) {
                    *c = f64::from(x);
                }
                for _ in 0..frame_skip {
                    data.step();
                }
            }
        })
    };

    // One environment.
    let single = {
        let mut env = envs::make_from_model(name, model.clone(), 0)?;
        let mut failure = None;
        let rate = timed(seconds, |round| {
            if let Err(e) = env.set_task(round % tasks) {
                failure.get_or_insert(e);
            }
            env.reset(round as u64);
            for t in 0..EPISODE_LEN {
                if let Err(e) = env.step(pick(round * EPISODE_LEN + t)) {
                    failure.get_or_insert(e);
                }
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        rate
    };

    // One environment per task, in a batch.
    let (batched, batch_envs, threads) = {
        let envs = (0..name.num_tasks())
            .map(|task| envs::make_from_model(name, model.clone(), task))
            .collect::<Result<Vec<_>, _>>()?;
        let n = envs.len();
        let mut batch = BatchEnv::new(envs, threads)?;
        let mut out = BatchStep::default();
        let mut flat = vec![0.0f32; n * act_dim];
        let mut seeds = vec![0u64; n];
        let mut failure = None;
        let rate = timed(seconds, |round| {
            for (i, s) in seeds.iter_mut().enumerate() {
                *s = (round * n + i) as u64;
            }
            if let Err(e) = batch.reset(&seeds, &mut out) {
                failure.get_or_insert(e);
            }
            for t in 0..EPISODE_LEN {
                for (i, chunk) in flat.chunks_mut(act_dim).enumerate() {
                    chunk.copy_from_slice(pick(round * EPISODE_LEN + t + 977 * i));
                }
                if let Err(e) = batch.step(&flat, &mut out) {
                    failure.get_or_insert(e);
                }
            }
        }) * n as f64;
        if let Some(e) = failure {
            return Err(e);
        }
        (rate, n, batch.threads())
    };

    Ok(BenchRow {
        env: name.to_string(),
        frame_skip,
        bare_physics: bare,
        single_env: single,
        batched,
        batch_envs,
        threads,
        single_vs_bare: single / bare,
        batched_vs_single: batched / single,
    })
}
