//! The dataset file: one safetensors file per task, `data/<env>/task-<k>.safetensors`.
//!
//! Tensors (all f32, little endian; n transitions in collection order, trajectories
//! contiguous and in time order):
//!
//! | name | shape | meaning |
//! |---|---|---|
//! | `obs` | `[n, obs]` | s_t (the environment's observation, no task conditioning) |
//! | `actions` | `[n, act]` | a_t in [-1, 1] |
//! | `rewards` | `[n]` | r_t |
//! | `next_obs` | `[n, obs]` | s_{t+1} |
//! | `terminals` | `[n]` | 1 on the last transition of a trajectory that terminated |
//! | `mc_return` | `[n]` | sum_{i >= t} gamma^(i-t) r_i within the trajectory |
//! | `terminal_obs` | `[n, obs]` | the trajectory's last observation s_L |
//! | `terminal_discount` | `[n]` | gamma^(L-t), 0 if the trajectory terminated |
//! | `train_step` | `[n]` | gradient updates the agent had done when it chose a_t (an exact integer; files hold at most 2^24 = 16,777,216 updates) |
//! | `episode` | `[n]` | trajectory index within this file, 0, 1, 2, ... (exact integers) |
//!
//! The derived fields (`mc_return`, `terminal_obs`, `terminal_discount`, `terminals`,
//! `next_obs`) come from `macaw_core::TaskBuffer::push`, trajectory by trajectory.
//! `__metadata__["macaw_data"]` is JSON ([`DataMeta`]): `format` = "macaw-task-data",
//! `format_version` = 1, `env`, `task`, `task_params`, `gamma`, `algo`, `mode`, `seed`,
//! `obs_dim`, `act_dim`. `__metadata__["macaw_sha256"]` is the checksum of every tensor and
//! the other metadata (`macaw_core::checkpoint::content_digest`); a file whose contents do not
//! match it is refused with an error naming it, a file without it (written before it existed)
//! is read as before.
//!
//! From Python, with only the `safetensors` package (and numpy):
//!
//! ```python
//! import json
//! from safetensors import safe_open
//! with safe_open("data/cheetah-vel/task-3.safetensors", framework="numpy") as f:
//!     meta = json.loads(f.metadata()["macaw_data"])
//!     obs, mc_return = f.get_tensor("obs"), f.get_tensor("mc_return")
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use macaw_core::batch::{TaskBuffer, Trajectory};
use macaw_core::tensor_file::TensorFile;
use serde::{Deserialize, Serialize};

use super::DataError;
use crate::envs::{EnvName, TaskParams};

/// `format` in the metadata.
pub const FORMAT: &str = "macaw-task-data";
/// The version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Metadata key.
pub const META_KEY: &str = "macaw_data";
/// Largest integer an f32 holds exactly.
pub const MAX_EXACT: u64 = 1 << 24;

/// What a file says about its data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataMeta {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Environment family name, as on the command line (e.g. `cheetah-vel`).
    pub env: String,
    /// Task id within the family.
    pub task: usize,
    /// The task's parameters; `None` where the source did not record them (imports).
    pub task_params: Option<TaskParams>,
    /// Discount factor of the derived fields (`mc_return`, `terminal_discount`).
    pub gamma: f64,
    /// "sac", "td3", or where the data came from ("hdf5-import").
    pub algo: String,
    /// "per-task" or "conditioned".
    pub mode: String,
    /// Seed of the run that collected the data (0 for imports).
    pub seed: u64,
    /// Observation length of the environment (no task conditioning).
    pub obs_dim: usize,
    /// Action length of the environment.
    pub act_dim: usize,
}

impl DataMeta {
    /// Metadata for `env` and `task` with the environment's dimensions and no task parameters.
    pub fn new(env: EnvName, task: usize, gamma: f64, algo: &str, mode: &str, seed: u64) -> Self {
        Self {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            env: env.as_str().into(),
            task,
            task_params: None,
            gamma,
            algo: algo.into(),
            mode: mode.into(),
            seed,
            obs_dim: env.obs_dim(),
            act_dim: env.act_dim(),
        }
    }
}

/// One task's data: the transitions as MACAW reads them, plus when and in which trajectory
/// each was collected.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskData {
    /// Where the data comes from (see [`DataMeta`]).
    pub meta: DataMeta,
    /// The transitions with their derived fields.
    pub buffer: TaskBuffer,
    /// Per transition: the agent's gradient updates when it acted.
    pub train_step: Vec<u64>,
    /// Per transition: trajectory index (0-based, non-decreasing, no gaps).
    pub episode: Vec<u32>,
}

/// A window of trajectories (the data-quality ablation: first / middle / last n).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Window {
    /// The first n trajectories.
    First(usize),
    /// The n trajectories around the middle: from (count - n) / 2.
    Middle(usize),
    /// The last n trajectories.
    Last(usize),
}

impl TaskData {
    /// An empty data set.
    pub fn new(meta: DataMeta) -> Self {
        Self {
            buffer: TaskBuffer::new(meta.obs_dim, meta.act_dim),
            meta,
            train_step: Vec::new(),
            episode: Vec::new(),
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.buffer.len()
    }

    /// Whether there are no transitions.
    pub fn is_empty(&self) -> bool {
        self.buffer.is_empty()
    }

    /// Number of trajectories.
    pub fn trajectories(&self) -> usize {
        self.episode.last().map_or(0, |&e| e as usize + 1)
    }

    /// Appends a trajectory (derived fields by core's `TaskBuffer::push`) with the agent's
    /// update count at each of its steps.
    pub fn push(&mut self, traj: &Trajectory, train_step: &[u64]) -> Result<(), DataError> {
        if train_step.len() != traj.rewards.len() {
            return Err(DataError::Config(format!(
                "trajectory of {} steps with {} train steps",
                traj.rewards.len(),
                train_step.len()
            )));
        }
        self.buffer
            .push(traj, self.meta.gamma)
            .map_err(|e| DataError::Config(e.to_string()))?;
        let e = self.trajectories() as u32;
        self.episode
            .extend(std::iter::repeat_n(e, train_step.len()));
        self.train_step.extend_from_slice(train_step);
        Ok(())
    }

    /// Transition range `[start, end)` of trajectories `[first, first + count)`.
    fn rows_of(&self, first: usize, count: usize) -> (usize, usize) {
        let lo = self.episode.partition_point(|&e| (e as usize) < first);
        let hi = self
            .episode
            .partition_point(|&e| (e as usize) < first + count);
        (lo, hi)
    }

    /// The trajectories of a window as a buffer (all of them when the window is larger than
    /// the data). Derived fields are per trajectory, so they are unchanged.
    pub fn window(&self, w: Window) -> TaskBuffer {
        let total = self.trajectories();
        let (first, count) = match w {
            Window::First(n) => (0, n.min(total)),
            Window::Middle(n) => {
                let n = n.min(total);
                ((total - n) / 2, n)
            }
            Window::Last(n) => {
                let n = n.min(total);
                (total - n, n)
            }
        };
        let (lo, hi) = self.rows_of(first, count);
        slice_buffer(&self.buffer, lo, hi)
    }

    /// Sum of rewards of each trajectory, in order.
    pub fn trajectory_returns(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.trajectories()];
        for (r, &e) in self.buffer.rewards.iter().zip(&self.episode) {
            out[e as usize] += f64::from(*r);
        }
        out
    }
}

/// Rows `[lo, hi)` of a buffer.
pub fn slice_buffer(b: &TaskBuffer, lo: usize, hi: usize) -> TaskBuffer {
    let (o, a) = (b.obs_dim, b.act_dim);
    TaskBuffer {
        obs_dim: o,
        act_dim: a,
        obs: b.obs[lo * o..hi * o].to_vec(),
        actions: b.actions[lo * a..hi * a].to_vec(),
        rewards: b.rewards[lo..hi].to_vec(),
        next_obs: b.next_obs[lo * o..hi * o].to_vec(),
        terminals: b.terminals[lo..hi].to_vec(),
        mc_return: b.mc_return[lo..hi].to_vec(),
        terminal_obs: b.terminal_obs[lo * o..hi * o].to_vec(),
        terminal_discount: b.terminal_discount[lo..hi].to_vec(),
    }
}

/// The transitions `idx` of a buffer as a buffer of their own.
pub fn select_buffer(buf: &TaskBuffer, idx: &[usize]) -> TaskBuffer {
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

/// The file of task `task` under `dir/<env>/` (the folder of [`EnvName::data_env`]).
pub fn task_path(dir: &Path, env: EnvName, task: usize) -> PathBuf {
    dir.join(env.data_env().as_str())
        .join(format!("task-{task}.safetensors"))
}

/// Writes `bytes` to a temporary file beside `path` (`<path>.tmp-<pid>`), syncs it, renames
/// it into place and syncs the folder, so `path` is either the old file or the complete new
/// one, and the new one survives a power loss once this returns. A temporary file left by a
/// killed writer is removed by [`super::durable::clean_stale_tmp`] on the next run.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp-{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)?;
    super::durable::sync_dir(path.parent().unwrap_or(Path::new("."))).map_err(io)
}

fn exact_ints<T: Copy + Into<u64>>(v: &[T]) -> Vec<f32> {
    v.iter().map(|&x| x.into() as f32).collect()
}

/// Serialises task data (the format above).
pub fn task_data_bytes(data: &TaskData) -> Result<Vec<u8>, DataError> {
    let b = &data.buffer;
    let (n, o, a) = (b.len(), b.obs_dim, b.act_dim);
    if data.train_step.len() != n || data.episode.len() != n {
        return Err(DataError::Config(format!(
            "{n} transitions with {} train steps and {} episode ids",
            data.train_step.len(),
            data.episode.len()
        )));
    }
    if data.train_step.iter().any(|&s| s >= MAX_EXACT) {
        return Err(DataError::Config(format!(
            "train_step above {MAX_EXACT} does not fit an f32 exactly"
        )));
    }
    let mut f = TensorFile::default();
    f.insert("obs", vec![n, o], b.obs.clone());
    f.insert("actions", vec![n, a], b.actions.clone());
    f.insert("rewards", vec![n], b.rewards.clone());
    f.insert("next_obs", vec![n, o], b.next_obs.clone());
    f.insert("terminals", vec![n], b.terminals.clone());
    f.insert("mc_return", vec![n], b.mc_return.clone());
    f.insert("terminal_obs", vec![n, o], b.terminal_obs.clone());
    f.insert("terminal_discount", vec![n], b.terminal_discount.clone());
    f.insert("train_step", vec![n], exact_ints(&data.train_step));
    f.insert("episode", vec![n], exact_ints(&data.episode));
    let meta = serde_json::to_string(&data.meta).map_err(|e| DataError::Config(e.to_string()))?;
    f.metadata.insert(META_KEY.into(), meta);
    macaw_core::checkpoint::seal(&mut f);
    Ok(f.to_bytes())
}

/// Writes one task's file atomically (temporary name, then rename).
pub fn write_task_data(path: &Path, data: &TaskData) -> Result<(), DataError> {
    write_atomic(path, &task_data_bytes(data)?)
}

/// Reads and checks one task's file.
pub fn read_task_data(path: &Path) -> Result<TaskData, DataError> {
    let bytes = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_task_data(path, &bytes)
}

/// Reads a file and checks that it holds data of `env` (of its [`EnvName::data_env`]).
pub fn read_task_data_for(path: &Path, env: EnvName) -> Result<TaskData, DataError> {
    let env = env.data_env();
    let data = read_task_data(path)?;
    if data.meta.env != env.as_str() {
        return Err(DataError::EnvMismatch {
            path: path.to_path_buf(),
            expected: env,
            found: data.meta.env,
        });
    }
    Ok(data)
}

/// Reads the data file of `task` of `env` ([`read_task_data_for`]) and checks that the file
/// holds that task's data, so a file renamed or copied to another task's name is refused.
pub fn read_task_file(path: &Path, env: EnvName, task: usize) -> Result<TaskData, DataError> {
    let data = read_task_data_for(path, env)?;
    if data.meta.task != task {
        return Err(DataError::TaskMismatch {
            path: path.to_path_buf(),
            expected: task,
            found: data.meta.task,
        });
    }
    Ok(data)
}

/// Parses and checks the bytes of a task file (`path` only names it in errors).
pub fn parse_task_data(path: &Path, bytes: &[u8]) -> Result<TaskData, DataError> {
    let p = || path.to_path_buf();
    let mut file =
        TensorFile::from_bytes(bytes).map_err(|source| DataError::Format { path: p(), source })?;
    // Files without a checksum (older ones) are accepted.
    macaw_core::checkpoint::verify_checksum(&file)
        .map_err(|message| DataError::Invalid { path: p(), message })?;
    let meta_json = file
        .metadata
        .get(META_KEY)
        .ok_or_else(|| DataError::Metadata {
            path: p(),
            message: format!("no '{META_KEY}' entry: not a macaw data file"),
        })?;
    let meta: DataMeta = serde_json::from_str(meta_json).map_err(|e| DataError::Metadata {
        path: p(),
        message: e.to_string(),
    })?;
    if meta.format != FORMAT {
        return Err(DataError::Metadata {
            path: p(),
            message: format!("format '{}', expected '{FORMAT}'", meta.format),
        });
    }
    if meta.format_version != FORMAT_VERSION {
        return Err(DataError::Version {
            path: p(),
            found: meta.format_version,
            expected: FORMAT_VERSION,
        });
    }
    let env: EnvName = meta.env.parse().map_err(|_| DataError::Metadata {
        path: p(),
        message: format!("unknown environment '{}'", meta.env),
    })?;
    let (o, a) = (meta.obs_dim, meta.act_dim);
    if (o, a) != (env.obs_dim(), env.act_dim()) {
        return Err(DataError::Metadata {
            path: p(),
            message: format!(
                "obs_dim {o} / act_dim {a} do not match {env} ({} / {})",
                env.obs_dim(),
                env.act_dim()
            ),
        });
    }
    let n = file
        .tensors
        .get("rewards")
        .ok_or_else(|| DataError::MissingTensor {
            path: p(),
            name: "rewards".into(),
        })?
        .shape
        .first()
        .copied()
        .unwrap_or(0);
    let mut take = |name: &str, shape: Vec<usize>| -> Result<Vec<f32>, DataError> {
        let t = file
            .tensors
            .remove(name)
            .ok_or_else(|| DataError::MissingTensor {
                path: p(),
                name: name.into(),
            })?;
        if t.shape != shape {
            return Err(DataError::Shape {
                path: p(),
                name: name.into(),
                expected: shape,
                got: t.shape,
            });
        }
        if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(DataError::NonFinite {
                path: p(),
                name: name.into(),
                index,
            });
        }
        Ok(t.data)
    };
    let buffer = TaskBuffer {
        obs_dim: o,
        act_dim: a,
        obs: take("obs", vec![n, o])?,
        actions: take("actions", vec![n, a])?,
        rewards: take("rewards", vec![n])?,
        next_obs: take("next_obs", vec![n, o])?,
        terminals: take("terminals", vec![n])?,
        mc_return: take("mc_return", vec![n])?,
        terminal_obs: take("terminal_obs", vec![n, o])?,
        terminal_discount: take("terminal_discount", vec![n])?,
    };
    let train_step = take("train_step", vec![n])?;
    let episode = take("episode", vec![n])?;
    let invalid = |message: String| DataError::Invalid { path: p(), message };
    let ints = |name: &str, v: &[f32]| -> Result<Vec<u64>, DataError> {
        v.iter()
            .enumerate()
            .map(|(i, &x)| {
                if x >= 0.0 && x.fract() == 0.0 && (x as u64) < MAX_EXACT {
                    Ok(x as u64)
                } else {
                    Err(invalid(format!(
                        "{name}[{i}] = {x} is not a non-negative integer"
                    )))
                }
            })
            .collect()
    };
    let train_step = ints("train_step", &train_step)?;
    let episode: Vec<u32> = ints("episode", &episode)?
        .into_iter()
        .map(|e| e as u32)
        .collect();
    let mut prev = 0u32;
    for (i, &e) in episode.iter().enumerate() {
        let ok = if i == 0 {
            e == 0
        } else {
            e == prev || e == prev + 1
        };
        if !ok {
            return Err(invalid(format!(
                "episode ids must count up from 0 without gaps; episode[{i}] = {e} after {prev}"
            )));
        }
        prev = e;
    }
    if let Some(i) = buffer.terminals.iter().position(|&t| t != 0.0 && t != 1.0) {
        return Err(invalid(format!("terminals[{i}] is not 0 or 1")));
    }
    if let Some(i) = buffer
        .terminal_discount
        .iter()
        .position(|&d| !(0.0..=1.0).contains(&d))
    {
        return Err(invalid(format!("terminal_discount[{i}] is outside [0, 1]")));
    }
    Ok(TaskData {
        meta,
        buffer,
        train_step,
        episode,
    })
}
