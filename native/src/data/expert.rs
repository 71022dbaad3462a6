//! Meta-World buffers from the package's scripted experts, with graded noise.
//!
//! SAC per task at the paper's scale (5M steps per class) is far beyond a 2-core machine, so
//! the default buffers imitate a learning agent's history instead: the episodes of each task
//! are recorded in order of a skill level that rises linearly from 0 (uniform random actions)
//! to 1 (the noiseless expert). At skill `k` each step takes a uniform random action with
//! probability `1 - k`, and otherwise the expert's action plus Gaussian noise of standard
//! deviation `(1 - k) * max_noise`, clipped to [-1, 1]. The buffers therefore span poor to
//! good behaviour, like SAC's replay buffers, but the good end is a hand-written controller
//! rather than a learned policy, and the middle is noise around it rather than a partly
//! trained policy (documented in native/README.md).
//!
//! Episode `e` of a task uses the class's setup `e mod 50` (so each buffer holds many goal
//! and object positions) and a reset seed derived from (seed, task, e). `train_step` holds
//! the environment steps the task had seen before each action (the "history" position).

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use macaw_core::batch::Trajectory;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::format::{task_path, write_atomic, write_task_data, DataMeta, TaskData};
use super::DataError;
use crate::envs::metaworld::{self, EpisodeStart, MetaWorld, MetaWorldStep, PoolConfig};
use crate::envs::EnvName;

/// `algo` in the files' metadata.
pub const ALGO: &str = "scripted-expert";
/// `mode` in the files' metadata.
pub const MODE: &str = "graded-noise";
/// The run's summary beside the task files.
pub const REPORT_FILE: &str = "collect-expert.json";

/// What to collect.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpertConfig {
    /// Task ids (classes) to collect.
    pub tasks: Vec<usize>,
    /// Episodes of 150 steps per task.
    pub episodes_per_task: usize,
    /// Noise standard deviation around the expert at skill 0.
    pub max_noise: f32,
    /// Discount of the returns written into the task files.
    pub gamma: f64,
    /// Seed of the reset seeds and of each task's noise generator.
    pub seed: u64,
}

impl ExpertConfig {
    /// Every ML45 class, 40 episodes each (6,000 transitions per task), noise up to 1.
    pub fn default_for(tasks: Vec<usize>) -> Self {
        ExpertConfig {
            tasks,
            episodes_per_task: 40,
            max_noise: 1.0,
            gamma: 0.99,
            seed: 0,
        }
    }
}

/// One recorded episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The class's setup the episode ran (`e mod 50` for episode `e`).
    pub setup: usize,
    /// Skill level of the episode, in [0, 1] (see [`skill`]).
    pub skill: f64,
    /// Undiscounted sum of the episode's rewards.
    #[serde(rename = "return")]
    pub ret: f64,
    /// The task's success test held at some step of the episode.
    pub success: bool,
}

/// One task's episodes, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskRecord {
    /// The task id.
    pub task: usize,
    /// The task's Meta-World class name.
    pub class: String,
    /// Its episodes in collection order (rising skill).
    pub episodes: Vec<EpisodeRecord>,
}

/// Skill level of episode `e` of `n`: 0 (random) to 1 (the noiseless expert), linear.
pub fn skill(e: usize, n: usize) -> f64 {
    if n <= 1 {
        1.0
    } else {
        e as f64 / (n - 1) as f64
    }
}

/// The reset seed of episode `e` of `task` (splitmix64 of the three).
fn reset_seed(seed: u64, task: usize, e: usize) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((task as u64) << 32)
        .wrapping_add(e as u64);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) >> 1 // below 2^63: gymnasium seeds must fit a signed integer
}

/// Collects `config` on `pool` (one slot per task). Returns each task's data and record.
pub fn collect(
    config: &ExpertConfig,
    pool: &mut MetaWorld,
    mut on_episode: impl FnMut(usize, &[TaskRecord]),
) -> Result<Vec<(TaskData, TaskRecord)>, DataError> {
    let env = EnvName::MetaWorldMl45;
    let n = config.tasks.len();
    if pool.num_envs() != n {
        return Err(DataError::Config(format!(
            "the pool has {} slots for {n} tasks",
            pool.num_envs()
        )));
    }
    for &t in &config.tasks {
        env.check_task(t)?;
    }
    if !(config.max_noise.is_finite() && config.max_noise >= 0.0) {
        return Err(DataError::Config(format!(
            "max_noise must be a finite number >= 0, got {}",
            config.max_noise
        )));
    }
    let (obs_dim, act_dim, len) = (
        metaworld::OBS_DIM,
        metaworld::ACT_DIM,
        metaworld::EPISODE_LEN,
    );
    let mut data: Vec<TaskData> = config
        .tasks
        .iter()
        .map(|&t| {
            let mut meta = DataMeta::new(env, t, config.gamma, ALGO, MODE, config.seed);
            meta.task_params = Some(pool.task_params(t)?);
            Ok(TaskData::new(meta))
        })
        .collect::<Result<_, DataError>>()?;
    let mut records: Vec<TaskRecord> = config
        .tasks
        .iter()
        .map(|&t| TaskRecord {
            task: t,
            class: pool.class_names()[t].clone(),
            episodes: Vec::new(),
        })
        .collect();
    let mut rngs: Vec<ChaCha8Rng> = config
        .tasks
        .iter()
        .map(|&t| ChaCha8Rng::seed_from_u64(reset_seed(config.seed ^ 0x5EED, t, usize::MAX)))
        .collect();
    let mut out = MetaWorldStep::default();
    let mut expert = Vec::new();
    let mut actions = vec![0.0f32; n * act_dim];
    let mut obs_row = vec![0.0f32; obs_dim];
    for e in 0..config.episodes_per_task {
        let k = skill(e, config.episodes_per_task);
        let noise = (1.0 - k) as f32 * config.max_noise;
        let setups = pool.setups_per_class();
        let starts: Vec<EpisodeStart> = config
            .tasks
            .iter()
            .map(|&t| EpisodeStart {
                task: t,
                setup: e % setups,
                seed: reset_seed(config.seed, t, e),
            })
            .collect();
        pool.reset(&starts, &mut out)?;
        let mut trajs: Vec<Trajectory> = (0..n)
            .map(|_| Trajectory {
                obs: Vec::with_capacity(len),
                actions: Vec::with_capacity(len),
                rewards: Vec::with_capacity(len),
                last_obs: Vec::new(),
                terminated: false,
            })
            .collect();
        let mut success = vec![false; n];
        for _ in 0..len {
            pool.expert_actions(&mut expert)?;
            for i in 0..n {
                let rng = &mut rngs[i];
                let a = &mut actions[i * act_dim..][..act_dim];
                if rng.random::<f64>() >= k {
                    a.iter_mut()
                        .for_each(|x| *x = rng.random_range(-1.0f32..=1.0));
                } else {
                    for (x, &ex) in a.iter_mut().zip(&expert[i * act_dim..][..act_dim]) {
                        let eps: f32 = StandardNormal.sample(rng);
                        *x = (ex + noise * eps).clamp(-1.0, 1.0);
                    }
                }
                out.obs_f32(i, &mut obs_row);
                trajs[i].obs.push(obs_row.clone());
                trajs[i].actions.push(a.to_vec());
            }
            pool.step(&actions, &mut out)?;
            for i in 0..n {
                trajs[i].rewards.push(out.rewards[i] as f32);
                success[i] |= out.success[i];
            }
        }
        for i in 0..n {
            out.obs_f32(i, &mut obs_row);
            trajs[i].last_obs = obs_row.clone();
            let ret = trajs[i].rewards.iter().map(|&r| f64::from(r)).sum();
            let first = (e * len) as u64;
            let steps: Vec<u64> = (first..first + len as u64).collect();
            data[i].push(&trajs[i], &steps)?;
            records[i].episodes.push(EpisodeRecord {
                setup: e % setups,
                skill: k,
                ret,
                success: success[i],
            });
        }
        on_episode(e + 1, &records);
    }
    Ok(data.into_iter().zip(records).collect())
}

/// Success rate and mean return of episodes `[lo, hi)` of a record.
pub fn summary(record: &TaskRecord, lo: usize, hi: usize) -> (f64, f64) {
    let eps = &record.episodes[lo.min(hi)..hi.min(record.episodes.len())];
    let n = eps.len().max(1) as f64;
    (
        eps.iter().filter(|e| e.success).count() as f64 / n,
        eps.iter().map(|e| e.ret).sum::<f64>() / n,
    )
}

/// `native collect --env metaworld-ml45`: starts the workers (one per core), collects, writes
/// `<out>/metaworld-ml45/task-<k>.safetensors` (atomically, each) and `collect-expert.json`.
/// Existing task files are an error unless `resume` is set, which keeps them and collects
/// only the missing tasks.
pub fn collect_command(
    config: &ExpertConfig,
    out: &Path,
    resume: bool,
    workers: Option<usize>,
) -> Result<Vec<PathBuf>, DataError> {
    let env = EnvName::MetaWorldMl45;
    let existing: Vec<usize> = config
        .tasks
        .iter()
        .copied()
        .filter(|&t| task_path(out, env, t).exists())
        .collect();
    if !existing.is_empty() && !resume {
        return Err(DataError::Config(format!(
            "{} already holds task files ({} of {}, e.g. task {}): pass --resume to keep them \
             and collect the rest, or choose another --out",
            out.join(env.as_str()).display(),
            existing.len(),
            config.tasks.len(),
            existing[0]
        )));
    }
    let todo = ExpertConfig {
        tasks: config
            .tasks
            .iter()
            .copied()
            .filter(|t| !existing.contains(t))
            .collect(),
        ..config.clone()
    };
    if todo.tasks.is_empty() {
        eprintln!("every task file is already there; nothing to collect");
        return Ok(Vec::new());
    }
    let mut pool_config = PoolConfig::new(todo.tasks.len());
    if let Some(w) = workers {
        pool_config.workers = w.max(1);
    }
    eprintln!(
        "starting {} Meta-World worker(s) for {} task(s)",
        pool_config.workers.min(todo.tasks.len()),
        todo.tasks.len()
    );
    let mut pool = MetaWorld::start(&pool_config)?;
    let bar = ProgressBar::new(todo.episodes_per_task as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "metaworld-ml45 [{elapsed_precise}] {wide_bar} {pos}/{len} episodes per task, eta {eta} {msg}",
        )
        .expect("valid template"),
    );
    let t0 = std::time::Instant::now();
    // Progress bars are hidden when stderr is not a terminal (nohup, CI): plain lines then.
    let plain_log = !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let results = collect(&todo, &mut pool, |e, records| {
        let succ = records
            .iter()
            .filter(|r| r.episodes.last().is_some_and(|x| x.success))
            .count();
        let message = format!(
            "success {succ}/{} at skill {:.2}",
            records.len(),
            skill(e - 1, todo.episodes_per_task)
        );
        if plain_log && (e % 10 == 0 || e == todo.episodes_per_task) {
            eprintln!(
                "episode {e}/{} of each task ({:.0} s): {message}",
                todo.episodes_per_task,
                t0.elapsed().as_secs_f64()
            );
        }
        bar.set_position(e as u64);
        bar.set_message(format!("| {message}"));
    })?;
    bar.finish();
    pool.close()?;
    let mut files = Vec::new();
    for (data, _) in &results {
        let path = task_path(out, env, data.meta.task);
        write_task_data(&path, data)?;
        files.push(path);
    }
    let records: Vec<&TaskRecord> = results.iter().map(|(_, r)| r).collect();
    let report = serde_json::json!({
        "config": &todo,
        "seconds": t0.elapsed().as_secs_f64(),
        "tasks": records,
    });
    let report_path = out.join(env.as_str()).join(REPORT_FILE);
    write_atomic(
        &report_path,
        serde_json::to_string_pretty(&report)
            .map_err(|e| DataError::Config(e.to_string()))?
            .as_bytes(),
    )?;
    let n = todo.episodes_per_task;
    let third = (n / 3).max(1);
    let (first, last): (Vec<_>, Vec<_>) = records
        .iter()
        .map(|r| (summary(r, 0, third).0, summary(r, n - third, n).0))
        .unzip();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "metaworld-ml45: {} task(s) x {n} episodes in {:.1} s; success rate {:.2} in the first \
         third of each buffer, {:.2} in the last; wrote {} file(s) and {}",
        records.len(),
        t0.elapsed().as_secs_f64(),
        mean(&first),
        mean(&last),
        files.len(),
        report_path.display()
    );
    Ok(files)
}
