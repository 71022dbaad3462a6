//! The collector: trains an RL agent from scratch and keeps its whole replay history, in
//! order, as the offline data of each task (MACAW appendix D.2), on a MuJoCo family or on
//! Meta-World through one Python worker ([`crate::envs::episodes`]).
//!
//! Two modes:
//! - **per-task** (the paper): one agent per task, trained on that task alone; its replay
//!   history is the task's buffer. Tasks are independent runs and can go in parallel
//!   processes (`--jobs`).
//! - **conditioned** (cheaper): one agent for all tasks, its observation extended by the
//!   task parameters ([`task_features`]), episodes round-robin over the tasks; each
//!   transition goes to its task's buffer without the conditioning. The agent shares what
//!   it learns about running between tasks, so the same quality costs far fewer
//!   environment steps and updates per task, but each buffer holds fewer early (poor)
//!   trajectories of its own task and the policy changes between a task's episodes.
//!
//! A run is a function of its configuration and seed: network initialisation, exploration
//! noise, random actions, minibatch indices all come from one ChaCha8 generator; every
//! episode resets from a seed derived from (seed, task, episode). Checkpoints (agent,
//! optimisers, replay, generator state, counters) are written between episodes to a
//! temporary file and renamed, so `--resume` after a kill continues exactly where the last
//! checkpoint was, without losing or duplicating transitions (episodes after it are
//! collected again, identically). A checkpoint carries a SHA-256 of its contents
//! ([`super::durable::seal_bytes`]) and its counters are checked against the replay and the
//! agent's update count on loading; the evaluations and recent successes so far travel in it,
//! so a resumed run reports the same ones as an uninterrupted run. A run holds the lock file
//! `<out>/<env>/checkpoints/<run>.lock` while it writes (a second run of the same tasks in
//! the same folder is refused) and removes the temporary files of killed writers there.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::backend::AutodiffBackend;
use macaw_core::batch::Trajectory;
use macaw_core::tensor_file::TensorFile;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::durable::{self, DirLock};
use super::format::{self, write_atomic, DataMeta, TaskData, MAX_EXACT};
use super::DataError;
use crate::envs::episodes::{self, Episode, TaskEpisodes};
use crate::envs::{EnvName, TaskParams};
use crate::rl::agent::{pack, unpack, Agent, Minibatch};
use crate::rl::host::{CollectorEngine, HostSac, HostTd3};
use crate::rl::sac::{Sac, SacConfig};
use crate::rl::td3::{Td3, Td3Config};

/// The default backend of the collectors.
pub type DefaultBackend = burn::backend::Autodiff<burn_flex::Flex>;

/// The RL algorithm whose agent collects the data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Soft actor-critic ([`Sac`], or [`HostSac`] on the host engine).
    Sac,
    /// TD3 ([`Td3`], or [`HostTd3`] on the host engine).
    Td3,
}

impl Algo {
    /// The name as the data's metadata records it (`sac`, `td3`).
    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::Td3 => "td3",
        }
    }
    /// The paper's choice: TD3 for Cheetah-Vel, SAC for the others.
    pub fn paper(env: EnvName) -> Self {
        match env {
            EnvName::CheetahVel | EnvName::CheetahVelOod => Algo::Td3,
            _ => Algo::Sac,
        }
    }
}

/// How a run's agents map to its tasks (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// One agent per task, trained on that task alone (the paper's).
    PerTask,
    /// One agent for all tasks of the run, its observation extended by [`task_features`].
    Conditioned,
}

impl Mode {
    /// The name as the data's metadata records it (`per-task`, `conditioned`).
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::PerTask => "per-task",
            Mode::Conditioned => "conditioned",
        }
    }
}

/// Everything that determines a run (one agent).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The family collected on.
    pub env: EnvName,
    /// Per-task mode: one task; conditioned: all tasks of the run.
    pub tasks: Vec<usize>,
    /// One agent per task or one conditioned agent.
    pub mode: Mode,
    /// The agent's algorithm.
    pub algo: Algo,
    /// The run's seed: the agent's generator and every episode's reset seed derive from it.
    pub seed: u64,
    /// Environment steps per task (the last episode is completed).
    pub steps_per_task: u64,
    /// Uniform random actions for the first this many environment steps of the agent.
    pub random_steps: u64,
    /// No updates before this many environment steps.
    pub update_after: u64,
    /// Gradient updates per environment step (1 in the papers).
    pub updates_per_step: u32,
    /// Transitions per gradient update's minibatch.
    pub batch_size: usize,
    /// Minibatches are drawn from the last this many transitions (the whole history is kept
    /// for the data all the same).
    pub replay_capacity: usize,
    /// Checkpoint every this many episodes (0: never).
    pub checkpoint_every: u64,
    /// Discount of the returns written into the task files (`mc_return`,
    /// `terminal_discount`); the agent's own discount is in `sac` or `td3`.
    pub gamma: f64,
    /// The SAC agent's settings (used when `algo` is SAC).
    pub sac: SacConfig,
    /// The TD3 agent's settings (used when `algo` is TD3).
    pub td3: Td3Config,
    /// The agents' implementation (checkpoints written before the choice existed are the
    /// tensor engine's).
    #[serde(default = "CollectorEngine::before_the_choice")]
    pub engine: CollectorEngine,
}

impl RunConfig {
    /// Standard settings for a run.
    pub fn new(env: EnvName, tasks: Vec<usize>, mode: Mode, algo: Algo, seed: u64) -> Self {
        Self {
            env,
            tasks,
            mode,
            algo,
            seed,
            steps_per_task: 10_000,
            random_steps: 5_000,
            update_after: 1_000,
            updates_per_step: 1,
            batch_size: 256,
            replay_capacity: 1_000_000,
            checkpoint_every: 25,
            gamma: 0.99,
            sac: SacConfig::default(),
            td3: Td3Config::default(),
            engine: CollectorEngine::Host,
        }
    }

    /// The run's name: `task-<k>` (per-task) or `conditioned`.
    pub fn name(&self) -> String {
        match self.mode {
            Mode::PerTask => format!("task-{}", self.tasks[0]),
            Mode::Conditioned => "conditioned".into(),
        }
    }

    fn total_steps(&self) -> u64 {
        self.steps_per_task * self.tasks.len() as u64
    }

    fn check(&self) -> Result<(), DataError> {
        if self.tasks.is_empty() {
            return Err(DataError::Config("no tasks".into()));
        }
        if self.mode == Mode::PerTask && self.tasks.len() != 1 {
            return Err(DataError::Config("a per-task run has one task".into()));
        }
        for &t in &self.tasks {
            self.env.check_task(t)?;
        }
        if self.batch_size == 0 || self.replay_capacity < self.batch_size {
            return Err(DataError::Config(
                "batch size 0 or above the replay capacity".into(),
            ));
        }
        if self.total_steps() * u64::from(self.updates_per_step) >= MAX_EXACT {
            return Err(DataError::Config(format!(
                "more than {MAX_EXACT} updates: train_step would not be exact in f32"
            )));
        }
        Ok(())
    }
}

/// What the conditioned agent sees of a task (appended to its observation): Cheetah-Vel the
/// goal velocity, Cheetah-Dir the direction, Ant-Dir (cos, sin) of the angle, Walker-Params
/// the log of every multiplier, Meta-World the class one-hot.
pub fn task_features(params: &TaskParams) -> Vec<f32> {
    match params {
        TaskParams::Velocity { goal_velocity } => vec![*goal_velocity as f32],
        TaskParams::Direction { direction } => vec![*direction as f32],
        TaskParams::Angle { angle } => vec![angle.cos() as f32, angle.sin() as f32],
        TaskParams::Physics(s) => s
            .body_mass
            .iter()
            .copied()
            .chain(s.body_inertia.iter().flatten().copied())
            .chain(s.dof_damping.iter().copied())
            .chain(s.geom_friction.iter().flatten().copied())
            .map(|m| m.ln() as f32)
            .collect(),
        TaskParams::Class { index, .. } => {
            let n = EnvName::MetaWorldMl45.num_tasks();
            let mut one_hot = vec![0.0; n];
            one_hot[(*index).min(n - 1)] = 1.0;
            one_hot
        }
    }
}

/// The reset seed of episode `episode` of task `task`.
pub fn reset_seed(seed: u64, task: usize, episode: u64) -> u64 {
    // SplitMix64 finaliser over the three numbers.
    let mut z = seed
        ^ (task as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ episode.wrapping_mul(0xbf58_476d_1ce4_e5b9).rotate_left(17);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The agent's generator seed of a run.
fn agent_seed(c: &RunConfig) -> u64 {
    reset_seed(
        c.seed ^ 0x5eed_a9e7,
        c.tasks[0],
        u64::MAX - c.tasks.len() as u64,
    )
}

/// The whole history: one row per environment step, in collection order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replay {
    /// Length of an observation (without the conditioning features).
    pub obs_dim: usize,
    /// Length of an action.
    pub act_dim: usize,
    /// Observations before each step, `obs_dim` per row.
    pub obs: Vec<f32>,
    /// The actions taken, `act_dim` per row.
    pub actions: Vec<f32>,
    /// The steps' rewards.
    pub rewards: Vec<f32>,
    /// Observations after each step, `obs_dim` per row.
    pub next_obs: Vec<f32>,
    /// 1 where the step terminated the episode.
    pub terminals: Vec<f32>,
    /// Index into the run's task list.
    pub slot: Vec<u32>,
    /// The run's episode counter.
    pub episode: Vec<u32>,
    /// The agent's update count when the step was taken (before that step's updates).
    pub train_step: Vec<u64>,
}

impl Replay {
    /// Rows (environment steps) held.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// Whether no step is held yet.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    fn to_file(&self) -> TensorFile {
        let n = self.len();
        let mut f = TensorFile::default();
        let ints = |v: &[u32]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        f.insert("obs", vec![n, self.obs_dim], self.obs.clone());
        f.insert("actions", vec![n, self.act_dim], self.actions.clone());
        f.insert("rewards", vec![n], self.rewards.clone());
        f.insert("next_obs", vec![n, self.obs_dim], self.next_obs.clone());
        f.insert("terminals", vec![n], self.terminals.clone());
        f.insert("slot", vec![n], ints(&self.slot));
        f.insert("episode", vec![n], ints(&self.episode));
        f.insert(
            "train_step",
            vec![n],
            self.train_step.iter().map(|&x| x as f32).collect(),
        );
        f
    }

    /// The replay of a checkpoint: every field present, each with `rows * width` values
    /// (checked arithmetic: a file may declare any dimensions) and the same rows as the
    /// others.
    fn from_file(mut f: TensorFile, obs_dim: usize, act_dim: usize) -> Result<Self, DataError> {
        let mut rows: Option<usize> = None;
        let mut take = |name: &str, width: usize| -> Result<Vec<f32>, DataError> {
            let t = f
                .tensors
                .remove(name)
                .ok_or_else(|| DataError::Checkpoint(format!("replay lacks '{name}'")))?;
            let n = t.shape.first().copied().unwrap_or(0);
            if n.checked_mul(width) != Some(t.data.len()) {
                return Err(DataError::Checkpoint(format!(
                    "replay '{name}' has shape {:?} and {} values, expected {width} per row",
                    t.shape,
                    t.data.len()
                )));
            }
            if *rows.get_or_insert(n) != n {
                return Err(DataError::Checkpoint(format!(
                    "replay '{name}' has {n} rows, the fields before it {}",
                    rows.unwrap_or(0)
                )));
            }
            Ok(t.data)
        };
        Ok(Replay {
            obs_dim,
            act_dim,
            obs: take("obs", obs_dim)?,
            actions: take("actions", act_dim)?,
            rewards: take("rewards", 1)?,
            next_obs: take("next_obs", obs_dim)?,
            terminals: take("terminals", 1)?,
            slot: take("slot", 1)?.into_iter().map(|x| x as u32).collect(),
            episode: take("episode", 1)?.into_iter().map(|x| x as u32).collect(),
            train_step: take("train_step", 1)?
                .into_iter()
                .map(|x| x as u64)
                .collect(),
        })
    }

    /// The trajectories of slot `slot`, in order, each with its train steps.
    pub fn trajectories(&self, slot: u32) -> Vec<(Trajectory, Vec<u64>)> {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut out: Vec<(Trajectory, Vec<u64>)> = Vec::new();
        let mut current: Option<u32> = None;
        for i in 0..self.len() {
            if self.slot[i] != slot {
                continue;
            }
            if current != Some(self.episode[i]) {
                current = Some(self.episode[i]);
                out.push((Trajectory::default(), Vec::new()));
            }
            let (t, steps) = out.last_mut().expect("pushed above");
            t.obs.push(self.obs[i * o..(i + 1) * o].to_vec());
            t.actions.push(self.actions[i * a..(i + 1) * a].to_vec());
            t.rewards.push(self.rewards[i]);
            t.last_obs = self.next_obs[i * o..(i + 1) * o].to_vec();
            t.terminated = self.terminals[i] == 1.0;
            steps.push(self.train_step[i]);
        }
        out
    }
}

/// Counters and generator state saved in a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CheckpointHeader {
    format: String,
    config: RunConfig,
    episodes_done: u64,
    env_steps: u64,
    /// Per slot.
    task_steps: Vec<u64>,
    rng_seed: Vec<u8>,
    rng_stream: u64,
    rng_word_pos: String,
    /// Evaluations so far (env steps, mean return).
    #[serde(default)]
    evals: Vec<(u64, f64)>,
    /// Success of the last [`RECENT_EPISODES`] episodes (families with a success test).
    #[serde(default)]
    recent_success: Vec<bool>,
}

/// Where a run is.
pub struct RunState<B: AutodiffBackend> {
    /// The run's settings.
    pub config: RunConfig,
    /// The agent being trained.
    pub agent: Box<dyn Agent>,
    /// The whole history so far.
    pub replay: Replay,
    rng: ChaCha8Rng,
    /// Episodes collected so far, over all tasks.
    pub episodes_done: u64,
    /// Environment steps taken so far, over all tasks.
    pub env_steps: u64,
    /// Environment steps taken so far per slot (index into `config.tasks`).
    pub task_steps: Vec<u64>,
    /// Evaluations so far: (env steps, mean deterministic return).
    pub evals: Vec<(u64, f64)>,
    /// Success of the last [`RECENT_EPISODES`] episodes, oldest first.
    pub recent_success: std::collections::VecDeque<bool>,
    features: Vec<Vec<f32>>,
    task_params: Vec<TaskParams>,
    _backend: std::marker::PhantomData<B>,
}

/// Progress reported after each episode.
#[derive(Clone, Debug)]
pub struct Progress {
    /// Environment steps of the run so far, this episode's included.
    pub env_steps: u64,
    /// Environment steps the run aims at: steps per task times tasks (the last episode
    /// of a task may go past its share).
    pub total_steps: u64,
    /// Gradient updates the agent has made so far.
    pub updates: u64,
    /// Episodes of the run so far, this one included.
    pub episode: u64,
    /// The episode's undiscounted sum of rewards.
    pub episode_return: f64,
    /// Whether the episode met the task's success test (Meta-World).
    pub success: Option<bool>,
    /// The episode's task id.
    pub task: usize,
}

/// Speed of a finished run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunStats {
    /// Environment steps taken by this invocation (after a resume, those since it).
    pub env_steps: u64,
    /// Gradient updates made by this invocation.
    pub updates: u64,
    /// Wall-clock seconds of the collection loop (evaluations and checkpoints included,
    /// the final evaluation and the writing of the task files not).
    pub seconds: f64,
    /// `env_steps / seconds`.
    pub env_steps_per_s: f64,
    /// `updates / seconds`.
    pub updates_per_s: f64,
}

impl<B: AutodiffBackend> RunState<B> {
    /// A fresh run.
    pub fn new(config: RunConfig, env: &dyn TaskEpisodes) -> Result<Self, DataError> {
        config.check()?;
        let task_params: Vec<TaskParams> = config
            .tasks
            .iter()
            .map(|&t| env.task_params_of(t))
            .collect::<Result<_, _>>()?;
        let features: Vec<Vec<f32>> = match config.mode {
            Mode::PerTask => vec![Vec::new()],
            Mode::Conditioned => task_params.iter().map(task_features).collect(),
        };
        let (o, a) = (config.env.obs_dim(), config.env.act_dim());
        let agent_obs = o + features[0].len();
        let mut rng = ChaCha8Rng::seed_from_u64(agent_seed(&config));
        let device = Default::default();
        let agent: Box<dyn Agent> = match (config.engine, config.algo) {
            (CollectorEngine::Host, Algo::Sac) => {
                Box::new(HostSac::new(agent_obs, a, config.sac.clone(), &mut rng))
            }
            (CollectorEngine::Host, Algo::Td3) => {
                Box::new(HostTd3::new(agent_obs, a, config.td3.clone(), &mut rng))
            }
            (CollectorEngine::Tensor, Algo::Sac) => Box::new(Sac::<B>::new(
                agent_obs,
                a,
                config.sac.clone(),
                &mut rng,
                &device,
            )),
            (CollectorEngine::Tensor, Algo::Td3) => Box::new(Td3::<B>::new(
                agent_obs,
                a,
                config.td3.clone(),
                &mut rng,
                &device,
            )),
        };
        Ok(Self {
            replay: Replay {
                obs_dim: o,
                act_dim: a,
                ..Default::default()
            },
            task_steps: vec![0; config.tasks.len()],
            config,
            agent,
            rng,
            episodes_done: 0,
            env_steps: 0,
            evals: Vec::new(),
            recent_success: Default::default(),
            features,
            task_params,
            _backend: std::marker::PhantomData,
        })
    }

    /// Whether every task has its `steps_per_task` environment steps.
    pub fn finished(&self) -> bool {
        self.task_steps
            .iter()
            .all(|&s| s >= self.config.steps_per_task)
    }

    /// The slot of the next episode: per task always 0; conditioned round-robin over the
    /// tasks that still need steps.
    fn next_slot(&self) -> usize {
        let n = self.config.tasks.len();
        (0..n)
            .map(|k| (self.episodes_done as usize + k) % n)
            .find(|&s| self.task_steps[s] < self.config.steps_per_task)
            .unwrap_or(0)
    }

    fn agent_obs(&self, obs: &[f32], slot: usize) -> Vec<f32> {
        let f = if self.config.mode == Mode::Conditioned {
            &self.features[slot][..]
        } else {
            &[]
        };
        obs.iter().chain(f).copied().collect()
    }

    fn minibatch(&mut self) -> Minibatch {
        let n = self.replay.len();
        let lo = n.saturating_sub(self.config.replay_capacity);
        let (o, a) = (self.replay.obs_dim, self.replay.act_dim);
        let mut b = Minibatch {
            len: self.config.batch_size,
            ..Default::default()
        };
        for _ in 0..self.config.batch_size {
            let i = self.rng.random_range(lo..n);
            let slot = self.replay.slot[i] as usize;
            let obs = self.agent_obs(&self.replay.obs[i * o..(i + 1) * o], slot);
            let next = self.agent_obs(&self.replay.next_obs[i * o..(i + 1) * o], slot);
            b.obs.extend(obs);
            b.next_obs.extend(next);
            b.actions.extend(&self.replay.actions[i * a..(i + 1) * a]);
            b.rewards.push(self.replay.rewards[i]);
            b.terminals.push(self.replay.terminals[i]);
        }
        b
    }

    /// Collects one episode (with the updates that go with its steps).
    pub fn run_episode(&mut self, env: &mut dyn TaskEpisodes) -> Result<Progress, DataError> {
        let slot = self.next_slot();
        let task = self.config.tasks[slot];
        let seed = reset_seed(self.config.seed, task, self.episodes_done);
        // The task's own episode count picks Meta-World's setup (exact there: its episodes
        // never end early; the MuJoCo families ignore it).
        let task_episode = self.task_steps[slot] / self.config.env.episode_len() as u64;
        let mut obs = env
            .reset(task, Episode::Collect(task_episode), seed)?
            .to_vec();
        let (o, a) = (self.replay.obs_dim, self.replay.act_dim);
        let mut ret = 0.0;
        let episode = self.episodes_done as u32;
        for _ in 0..self.config.env.episode_len() {
            let action: Vec<f32> = if self.env_steps < self.config.random_steps {
                (0..a)
                    .map(|_| self.rng.random_range(-1.0f32..1.0))
                    .collect()
            } else {
                let x = self.agent_obs(&obs, slot);
                self.agent.act(&x, true, &mut self.rng)
            };
            let train_step = self.agent.updates();
            let s = env.step(&action)?;
            ret += s.reward;
            let r = &mut self.replay;
            r.obs.extend(&obs);
            r.actions.extend(&action);
            r.rewards.push(s.reward as f32);
            r.next_obs.extend(s.obs);
            r.terminals.push(if s.terminated { 1.0 } else { 0.0 });
            r.slot.push(slot as u32);
            r.episode.push(episode);
            r.train_step.push(train_step);
            let done = s.done();
            obs.clear();
            obs.extend_from_slice(&r.next_obs[r.next_obs.len() - o..]);
            self.env_steps += 1;
            self.task_steps[slot] += 1;
            if self.env_steps >= self.config.update_after
                && self.replay.len() >= self.config.batch_size
            {
                for _ in 0..self.config.updates_per_step {
                    let b = self.minibatch();
                    self.agent.update(&b, &mut self.rng);
                }
            }
            if done {
                break;
            }
        }
        self.episodes_done += 1;
        Ok(Progress {
            env_steps: self.env_steps,
            total_steps: self.config.total_steps(),
            updates: self.agent.updates(),
            episode: self.episodes_done,
            episode_return: ret,
            success: env.episode_success(),
            task,
        })
    }

    /// Mean return of the deterministic policy over `episodes` episodes of `task` (reset
    /// seeds apart from the collection's; the run's generator is not touched).
    pub fn evaluate(
        &self,
        env: &mut dyn TaskEpisodes,
        slot: usize,
        episodes: u64,
    ) -> Result<f64, DataError> {
        let task = self.config.tasks[slot];
        let mut dummy = ChaCha8Rng::seed_from_u64(0);
        let mut total = 0.0;
        for e in 0..episodes {
            let seed = reset_seed(!self.config.seed, task, e);
            let mut obs = env.reset(task, Episode::Evaluate(e), seed)?.to_vec();
            for _ in 0..self.config.env.episode_len() {
                let x = self.agent_obs(&obs, slot);
                let action = self.agent.act(&x, false, &mut dummy);
                let s = env.step(&action)?;
                total += s.reward;
                obs.clear();
                obs.extend_from_slice(s.obs);
                if s.done() {
                    break;
                }
            }
        }
        Ok(total / episodes as f64)
    }

    /// The data of every task of the run.
    pub fn task_data(&self) -> Result<Vec<TaskData>, DataError> {
        let c = &self.config;
        let mut out = Vec::new();
        for (slot, &task) in c.tasks.iter().enumerate() {
            let mut meta = DataMeta::new(
                c.env,
                task,
                c.gamma,
                c.algo.as_str(),
                c.mode.as_str(),
                c.seed,
            );
            meta.task_params = Some(self.task_params[slot].clone());
            let mut data = TaskData::new(meta);
            for (traj, steps) in self.replay.trajectories(slot as u32) {
                data.push(&traj, &steps)?;
            }
            out.push(data);
        }
        Ok(out)
    }

    /// Writes the checkpoint (temporary file, then rename).
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), DataError> {
        let header = CheckpointHeader {
            format: "macaw-collect-checkpoint-1".into(),
            config: self.config.clone(),
            episodes_done: self.episodes_done,
            env_steps: self.env_steps,
            task_steps: self.task_steps.clone(),
            rng_seed: self.rng.get_seed().to_vec(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos().to_string(),
            evals: self.evals.clone(),
            recent_success: self.recent_success.iter().copied().collect(),
        };
        let header =
            serde_json::to_vec(&header).map_err(|e| DataError::Checkpoint(e.to_string()))?;
        let agent = self.agent.save()?;
        let replay = self.replay.to_file().to_bytes();
        write_atomic(
            path,
            &durable::seal_bytes(&pack(&[&header, &agent, &replay])),
        )
    }

    /// Restores a checkpoint of a run with this configuration.
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<(), DataError> {
        let bytes = std::fs::read(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let payload = durable::open_sealed(path, &bytes, "collector checkpoint")?;
        let bad = |what: String| DataError::Checkpoint(format!("{}: {what}", path.display()));
        let s = unpack(payload).map_err(|e| bad(e.to_string()))?;
        if s.len() != 3 {
            return Err(DataError::Checkpoint(format!(
                "{}: not a collector checkpoint",
                path.display()
            )));
        }
        let h: CheckpointHeader = serde_json::from_slice(s[0]).map_err(|e| bad(e.to_string()))?;
        if h.config != self.config {
            return Err(DataError::Checkpoint(format!(
                "{} was written by a run with other settings; delete it or run with the same \
                 arguments",
                path.display()
            )));
        }
        self.agent.load(s[1])?;
        let f = TensorFile::from_bytes(s[2]).map_err(|e| DataError::Checkpoint(e.to_string()))?;
        self.replay = Replay::from_file(f, self.replay.obs_dim, self.replay.act_dim)?;
        let seed: [u8; 32] = h
            .rng_seed
            .as_slice()
            .try_into()
            .map_err(|_| DataError::Checkpoint("bad generator seed".into()))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(h.rng_stream);
        rng.set_word_pos(
            h.rng_word_pos
                .parse()
                .map_err(|_| DataError::Checkpoint("bad generator position".into()))?,
        );
        self.rng = rng;
        self.episodes_done = h.episodes_done;
        self.env_steps = h.env_steps;
        self.task_steps = h.task_steps;
        self.evals = h.evals;
        self.recent_success = h.recent_success.into_iter().collect();
        self.check_counters().map_err(bad)
    }

    /// The counters of a restored run against its replay and agent: the replay holds
    /// `env_steps` rows in `episodes_done` episodes, the tasks' step counts sum to
    /// `env_steps`, and the agent made the updates that many steps make.
    fn check_counters(&self) -> Result<(), String> {
        let c = &self.config;
        let n = self.replay.len() as u64;
        if n != self.env_steps {
            return Err(format!(
                "the replay holds {n} steps, the header says {}",
                self.env_steps
            ));
        }
        if self.task_steps.len() != c.tasks.len()
            || self.task_steps.iter().sum::<u64>() != self.env_steps
        {
            return Err(format!(
                "per-task step counts {:?} do not add up to {} steps",
                self.task_steps, self.env_steps
            ));
        }
        let episodes = self.replay.episode.last().map_or(0, |&e| u64::from(e) + 1);
        if episodes != self.episodes_done {
            return Err(format!(
                "the replay holds {episodes} episodes, the header says {}",
                self.episodes_done
            ));
        }
        // Updates follow every step from max(update_after, batch_size) on.
        let first = c.update_after.max(c.batch_size as u64).max(1);
        let updates = (self.env_steps + 1).saturating_sub(first) * u64::from(c.updates_per_step);
        if self.agent.updates() != updates {
            return Err(format!(
                "the agent made {} updates, {} steps make {updates}",
                self.agent.updates(),
                self.env_steps
            ));
        }
        if self.evals.windows(2).any(|w| w[0].0 >= w[1].0)
            || self.evals.last().is_some_and(|e| e.0 > self.env_steps)
        {
            return Err("evaluations out of order or after the checkpoint".into());
        }
        Ok(())
    }
}

/// Where a run keeps its checkpoint and progress.
pub fn checkpoint_path(out: &Path, config: &RunConfig) -> PathBuf {
    out.join(config.env.as_str())
        .join("checkpoints")
        .join(format!("{}.ckpt", config.name()))
}

/// Called after each episode.
pub type EpisodeHook = Box<dyn FnMut(&Progress)>;
/// Called after each evaluation with (env steps, mean return).
pub type EvalHook = Box<dyn FnMut(u64, f64)>;

/// Options of [`run`] that do not change the data.
#[derive(Default)]
pub struct RunOptions {
    /// Continue from the run's checkpoint if there is one (without it, an existing
    /// checkpoint is an error).
    pub resume: bool,
    /// Called after each episode.
    pub on_episode: Option<EpisodeHook>,
    /// Evaluate the deterministic policy of slot 0 every this many env steps (0: never).
    pub eval_every: u64,
    /// Called after each evaluation with (env steps, mean return).
    pub on_eval: Option<EvalHook>,
}

/// Result of [`run`].
pub struct RunOutput {
    /// The task files written, one per task of the run.
    pub files: Vec<PathBuf>,
    /// Speed of this invocation.
    pub stats: RunStats,
    /// (env steps, mean deterministic return) pairs.
    pub evals: Vec<(u64, f64)>,
    /// Mean deterministic return of slot 0 over 5 episodes at the end (when evaluating).
    pub final_eval: Option<f64>,
    /// (successes, episodes) among the last [`RECENT_EPISODES`] episodes of the run (before
    /// and after a resume), on families with a success test (Meta-World).
    pub recent_success: Option<(usize, usize)>,
}

/// Episodes [`RunOutput::recent_success`] counts.
pub const RECENT_EPISODES: usize = 20;

/// A whole run: (resume,) collect with checkpoints, write the task files, remove the
/// checkpoint.
pub fn run<B: AutodiffBackend>(
    config: RunConfig,
    models_dir: &Path,
    out: &Path,
    mut opts: RunOptions,
) -> Result<RunOutput, DataError> {
    let mut env = episodes::make(config.env, models_dir, config.tasks[0])?;
    let mut eval_env = match opts.eval_every {
        0 => None,
        _ => Some(episodes::make(config.env, models_dir, config.tasks[0])?),
    };
    let ckpt = checkpoint_path(out, &config);
    let lock = DirLock::acquire(
        &ckpt.with_extension("lock"),
        &format!("collection of {} in {}", config.name(), out.display()),
    )?;
    let data_dir = out.join(config.env.data_env().as_str());
    for dir in [Some(data_dir.as_path()), ckpt.parent()]
        .into_iter()
        .flatten()
    {
        durable::clean_stale_tmp(dir);
    }
    let mut state = RunState::<B>::new(config, env.as_ref())?;
    if ckpt.exists() {
        if !opts.resume {
            return Err(DataError::Checkpoint(format!(
                "{} exists (an interrupted run): pass --resume to continue it, or delete it",
                ckpt.display()
            )));
        }
        state.load_checkpoint(&ckpt)?;
    }
    let start = Instant::now();
    let (steps0, updates0) = (state.env_steps, state.agent.updates());
    let every = state.config.checkpoint_every;
    while !state.finished() {
        let before = state.env_steps;
        let p = state.run_episode(env.as_mut())?;
        if let Some(ok) = p.success {
            if state.recent_success.len() == RECENT_EPISODES {
                state.recent_success.pop_front();
            }
            state.recent_success.push_back(ok);
        }
        if let Some(f) = opts.on_episode.as_mut() {
            f(&p);
        }
        if opts.eval_every > 0 && before / opts.eval_every != state.env_steps / opts.eval_every {
            let eval_env = eval_env.as_mut().expect("made when evaluating");
            let ret = state.evaluate(eval_env.as_mut(), 0, 1)?;
            state.evals.push((state.env_steps, ret));
            if let Some(f) = opts.on_eval.as_mut() {
                f(state.env_steps, ret);
            }
        }
        if every > 0 && state.episodes_done.is_multiple_of(every) && !state.finished() {
            state.save_checkpoint(&ckpt)?;
            durable::test_pause("MACAW_TEST_PAUSE_AFTER_CHECKPOINT");
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let (steps, updates) = (state.env_steps - steps0, state.agent.updates() - updates0);
    let final_eval = if opts.eval_every > 0 {
        let eval_env = eval_env.as_mut().expect("made when evaluating");
        Some(state.evaluate(eval_env.as_mut(), 0, 5)?)
    } else {
        None
    };
    let mut files = Vec::new();
    for data in state.task_data()? {
        let path = format::task_path(out, data.meta.env.parse()?, data.meta.task);
        format::write_task_data(&path, &data)?;
        files.push(path);
    }
    if ckpt.exists() {
        std::fs::remove_file(&ckpt).map_err(|source| DataError::Io {
            path: ckpt.clone(),
            source,
        })?;
    }
    drop(lock);
    // The checkpoint folder goes too when nothing else is in it (other runs' checkpoints or
    // locks keep it).
    if let Some(dir) = ckpt.parent() {
        let _ = std::fs::remove_dir(dir);
    }
    let recent = &state.recent_success;
    Ok(RunOutput {
        files,
        stats: RunStats {
            env_steps: steps,
            updates,
            seconds,
            env_steps_per_s: steps as f64 / seconds.max(1e-9),
            updates_per_s: updates as f64 / seconds.max(1e-9),
        },
        evals: state.evals.clone(),
        final_eval,
        recent_success: (!recent.is_empty())
            .then(|| (recent.iter().filter(|&&ok| ok).count(), recent.len())),
    })
}
