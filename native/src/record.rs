//! Rollout recording: the states (qpos, qvel), actions and rewards of one episode, written
//! as a JSON file that the demos replay by setting `qpos` frame by frame (every frame is one
//! environment step, `dt` seconds).
//!
//! # File format (`"format": "macaw-rollout"`, `"version": 1`)
//!
//! ```text
//! {
//!   "format": "macaw-rollout", "version": 1,
//!   "env": "cheetah-vel",            // family name, as on the command line
//!   "task": 3,                       // task id within the family
//!   "task_params": {"kind": "velocity", "goal_velocity": 0.3},
//!   "model_file": "half_cheetah.xml",// in models/mjcf
//!   "mujoco_version": "3.17.0",
//!   "timestep": 0.01, "frame_skip": 5, "dt": 0.05,
//!   "nq": 9, "nv": 9, "obs_dim": 20, "act_dim": 6,
//!   "seed": 0,                       // reset seed
//!   "policy": "random",              // what chose the actions
//!   "steps": 200,                    // number of environment steps T
//!   "qpos": [[...nq], ...],          // T + 1 rows: the start state, then after each step
//!   "qvel": [[...nv], ...],          // T + 1 rows
//!   "actions": [[...act_dim], ...],  // T rows (f32 values)
//!   "rewards": [...],                // T values
//!   "terminated": [...],             // T booleans (the family's termination rule)
//!   "total_reward": -123.4
//! }
//! ```
//! Numbers are written with shortest round-trip formatting, so re-simulating the actions
//! from `qpos[0]`, `qvel[0]` reproduces the file exactly ([`Rollout::replay_error`]).
//!
//! [`Recorder`] preallocates for a whole episode; [`Recorder::record`] does not allocate.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::envs::{Env, EnvError, TaskParams, EPISODE_LEN};
use crate::mujoco::MUJOCO_VERSION;

/// The largest state value a rollout may hold (MuJoCo's `mjMAXVAL`).
pub const MAX_STATE: f64 = 1e10;

/// The `format` tag of every rollout file.
pub const FORMAT: &str = "macaw-rollout";
/// The version of the rollout file format that this crate writes and reads.
pub const VERSION: u32 = 1;

/// Errors from saving, loading, validating and replaying rollouts.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be written.
    #[error("could not write {path}: {source}")]
    Write {
        /// The file, as displayed.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file could not be read.
    #[error("could not read {path}: {source}")]
    Read {
        /// The file, as displayed.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON of the rollout layout.
    #[error("{path} is not a rollout file: {message}")]
    Parse {
        /// The file, as displayed.
        path: String,
        /// What the JSON parser reported.
        message: String,
    },
    /// The rollout is inconsistent (format tag, lengths, values MuJoCo cannot simulate), or
    /// replaying it on the given environment is impossible or gives non-finite deviations.
    #[error("rollout file is inconsistent: {0}")]
    Invalid(String),
    /// The environment rejected the recorded state or an action.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// One recorded episode (see the module docs for the file layout).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Environment family name, as on the command line (e.g. `cheetah-vel`).
    pub env: String,
    /// Task id within the family.
    pub task: usize,
    /// The task's parameters (goal velocity, direction, physics scales, ...).
    pub task_params: TaskParams,
    /// File name of the MJCF model in `models/mjcf`.
    pub model_file: String,
    /// MuJoCo version the episode was simulated with.
    pub mujoco_version: String,
    /// Physics timestep in seconds.
    pub timestep: f64,
    /// Physics steps per environment step.
    pub frame_skip: usize,
    /// Seconds per environment step (`timestep * frame_skip`); one replay frame.
    pub dt: f64,
    /// Length of each `qpos` row (generalised coordinates).
    pub nq: usize,
    /// Length of each `qvel` row (degrees of freedom).
    pub nv: usize,
    /// Observation length of the environment.
    pub obs_dim: usize,
    /// Length of each `actions` row.
    pub act_dim: usize,
    /// Seed the environment was reset with.
    pub seed: u64,
    /// What chose the actions: `random`, `zero` or the name of a trained policy.
    pub policy: String,
    /// Number of environment steps T.
    pub steps: usize,
    /// T + 1 rows of `nq` values: the start state, then the state after each step.
    pub qpos: Vec<Vec<f64>>,
    /// T + 1 rows of `nv` values, like `qpos`.
    pub qvel: Vec<Vec<f64>>,
    /// T rows of `act_dim` values: the action passed to each step.
    pub actions: Vec<Vec<f32>>,
    /// T per-step rewards.
    pub rewards: Vec<f64>,
    /// T flags: whether the family's termination rule fired at that step.
    pub terminated: Vec<bool>,
    /// Sum of `rewards`.
    pub total_reward: f64,
}

/// Collects an episode into preallocated flat buffers.
#[derive(Debug)]
pub struct Recorder {
    nq: usize,
    nv: usize,
    act_dim: usize,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Vec<f32>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
}

impl Recorder {
    /// Room for `max_steps` steps (usually [`EPISODE_LEN`]); more still works but may
    /// allocate.
    pub fn new(env: &dyn Env, max_steps: usize) -> Self {
        let (nq, nv, act_dim) = (env.nq(), env.nv(), env.act_dim());
        Self {
            nq,
            nv,
            act_dim,
            qpos: Vec::with_capacity((max_steps + 1) * nq),
            qvel: Vec::with_capacity((max_steps + 1) * nv),
            actions: Vec::with_capacity(max_steps * act_dim),
            rewards: Vec::with_capacity(max_steps),
            terminated: Vec::with_capacity(max_steps),
        }
    }

    /// Room for one full episode of [`EPISODE_LEN`] steps.
    pub fn for_episode(env: &dyn Env) -> Self {
        Self::new(env, EPISODE_LEN)
    }

    /// Clears the buffers (keeping their memory) and records the start state.
    pub fn start(&mut self, env: &dyn Env) {
        self.qpos.clear();
        self.qvel.clear();
        self.actions.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.qpos.extend_from_slice(env.qpos());
        self.qvel.extend_from_slice(env.qvel());
    }

    /// Records one step: the action taken and the state, reward and termination after it.
    pub fn record(&mut self, env: &dyn Env, action: &[f32], reward: f64, terminated: bool) {
        self.qpos.extend_from_slice(env.qpos());
        self.qvel.extend_from_slice(env.qvel());
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.terminated.push(terminated);
    }

    /// Number of steps recorded since the last [`Recorder::start`].
    pub fn steps(&self) -> usize {
        self.rewards.len()
    }

    /// Builds the rollout (allocates; call once per episode).
    pub fn finish(&self, env: &dyn Env, seed: u64, policy: &str) -> Rollout {
        let rows = |v: &[f64], n: usize| v.chunks(n).map(<[f64]>::to_vec).collect();
        Rollout {
            format: FORMAT.to_string(),
            version: VERSION,
            env: env.name().to_string(),
            task: env.task(),
            task_params: env.task_params(),
            model_file: env.name().model_file().to_string(),
            mujoco_version: MUJOCO_VERSION.to_string(),
            timestep: env.timestep(),
            frame_skip: env.name().frame_skip(),
            dt: env.dt(),
            nq: self.nq,
            nv: self.nv,
            obs_dim: env.obs_dim(),
            act_dim: self.act_dim,
            seed,
            policy: policy.to_string(),
            steps: self.steps(),
            qpos: rows(&self.qpos, self.nq),
            qvel: rows(&self.qvel, self.nv),
            actions: self
                .actions
                .chunks(self.act_dim)
                .map(<[f32]>::to_vec)
                .collect(),
            rewards: self.rewards.clone(),
            terminated: self.terminated.clone(),
            total_reward: self.rewards.iter().sum(),
        }
    }
}

impl Rollout {
    /// Writes the rollout to `path` as JSON.
    pub fn save(&self, path: &Path) -> Result<(), RecordError> {
        let text = serde_json::to_string(self).expect("a rollout always serialises");
        std::fs::write(path, text).map_err(|source| RecordError::Write {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a rollout file and checks it with [`Rollout::validate`].
    pub fn load(path: &Path) -> Result<Self, RecordError> {
        let text = std::fs::read_to_string(path).map_err(|source| RecordError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let r: Rollout = serde_json::from_str(&text).map_err(|e| RecordError::Parse {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        r.validate()?;
        Ok(r)
    }

    /// Checks the format tag and that all arrays agree in length.
    pub fn validate(&self) -> Result<(), RecordError> {
        let bad = |m: String| Err(RecordError::Invalid(m));
        if self.format != FORMAT || self.version != VERSION {
            return bad(format!("format {} v{}", self.format, self.version));
        }
        let t = self.steps;
        if t > crate::limits::MAX_ROLLOUT_STEPS {
            return bad(format!(
                "{t} steps, above the limit of {}",
                crate::limits::MAX_ROLLOUT_STEPS
            ));
        }
        if self.qpos.len() != t + 1 || self.qvel.len() != t + 1 {
            return bad(format!("{} steps need {} states", t, t + 1));
        }
        if self.actions.len() != t || self.rewards.len() != t || self.terminated.len() != t {
            return bad(format!("{t} steps need {t} actions, rewards and flags"));
        }
        if self.qpos.iter().any(|q| q.len() != self.nq)
            || self.qvel.iter().any(|q| q.len() != self.nv)
            || self.actions.iter().any(|a| a.len() != self.act_dim)
        {
            return bad("row lengths differ from nq / nv / act_dim".into());
        }
        // MuJoCo treats values beyond 1e10 (mjMAXVAL) as a diverged simulation and resets
        // the state, so a replay from them would compare against another trajectory.
        let sane = |rows: &[Vec<f64>]| rows.iter().flatten().all(|v| v.abs() <= MAX_STATE);
        if !sane(&self.qpos) || !sane(&self.qvel) {
            return bad(format!(
                "qpos or qvel holds non-finite values or values beyond {MAX_STATE:e}, which \
                 MuJoCo cannot simulate"
            ));
        }
        if !self.actions.iter().flatten().all(|v| v.is_finite())
            || !self.rewards.iter().all(|v| v.is_finite())
        {
            return bad("actions or rewards hold NaN or infinite values".into());
        }
        Ok(())
    }

    /// Re-simulates the recorded actions from the recorded start state on `env` (which must
    /// be the same family and task) and returns the largest absolute difference of qpos,
    /// qvel and rewards from the file.
    pub fn replay_error(&self, env: &mut dyn Env) -> Result<f64, RecordError> {
        if env.name().as_str() != self.env || env.task() != self.task {
            return Err(RecordError::Invalid(format!(
                "recorded on {} task {}, replayed on {} task {}",
                self.env,
                self.task,
                env.name(),
                env.task()
            )));
        }
        env.set_state(&self.qpos[0], &self.qvel[0])?;
        let mut err = 0.0f64;
        // f64::max ignores NaN, so a NaN difference is caught here, not hidden.
        let mut worst = |d: f64, what: &str, t: usize| {
            if !d.is_finite() {
                return Err(RecordError::Invalid(format!(
                    "replaying step {t} gave a non-finite {what} deviation ({d}): the recorded \
                     states cannot be reproduced"
                )));
            }
            err = err.max(d);
            Ok(())
        };
        for t in 0..self.steps {
            let r = env.step(&self.actions[t])?.reward;
            worst((r - self.rewards[t]).abs(), "reward", t)?;
            for (a, b) in env.qpos().iter().zip(&self.qpos[t + 1]) {
                worst((a - b).abs(), "qpos", t)?;
            }
            for (a, b) in env.qvel().iter().zip(&self.qvel[t + 1]) {
                worst((a - b).abs(), "qvel", t)?;
            }
        }
        Ok(err)
    }
}

/// What chooses the actions of a recorded episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimplePolicy {
    /// Uniform in [-1, 1] from a generator seeded with the episode seed.
    Random,
    /// All zeros.
    Zero,
}

impl SimplePolicy {
    /// The name written into a rollout's `policy` field.
    pub fn as_str(self) -> &'static str {
        match self {
            SimplePolicy::Random => "random",
            SimplePolicy::Zero => "zero",
        }
    }
}

/// Resets `env` with `seed`, runs up to `max_steps` steps (stopping when the episode ends)
/// and returns the recording.
pub fn record_episode(
    env: &mut dyn Env,
    seed: u64,
    max_steps: usize,
    policy: SimplePolicy,
) -> Result<Rollout, RecordError> {
    use rand::Rng;
    let mut rng = crate::envs::rng(seed ^ 0x5eed_ac71_0000_0000);
    let mut action = vec![0.0f32; env.act_dim()];
    let mut rec = Recorder::new(&*env, max_steps);
    env.reset(seed);
    rec.start(&*env);
    for _ in 0..max_steps {
        if policy == SimplePolicy::Random {
            action
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.0..=1.0));
        }
        let s = env.step(&action)?;
        let (reward, terminated, done) = (s.reward, s.terminated, s.done());
        rec.record(&*env, &action, reward, terminated);
        if done {
            break;
        }
    }
    Ok(rec.finish(&*env, seed, policy.as_str()))
}
