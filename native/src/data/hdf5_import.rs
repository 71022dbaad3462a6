//! Import of the MACAW authors' HDF5 offline buffers (cargo feature `hdf5`).
//!
//! The authors' reference code (`src/utils.py`, class `ReplayBuffer`: `save`, `__init__`
//! with `load_from`, `add_trajectory`) keeps one HDF5 file per task, with these datasets
//! (N rows; h5py writes them LZF-compressed, so the `lzf` filter is needed to read them):
//!
//! | dataset | shape | type | meaning |
//! |---|---|---|---|
//! | `obs` | `[N, obs]` | f32 | s_t |
//! | `actions` | `[N, act]` | f32 | a_t |
//! | `rewards` | `[N, 1]` | f32 | r_t |
//! | `next_obs` | `[N, obs]` | f32 | s_{t+1} |
//! | `terminals` | `[N, 1]` | bool | the environment's `done` on that step |
//! | `mc_rewards` | `[N, 1]` | f32 | sum_{i >= t} gamma^(i-t) r_i within the trajectory |
//! | `terminal_obs` | `[N, obs]` | f32 | the trajectory's last observation s_L |
//! | `terminal_discounts` | `[N, 1]` | f32 | gamma^(L-t), also after a termination |
//! | `discount_factor` | scalar | f64 | gamma |
//!
//! Trajectories are contiguous and follow each other in collection order, but each one is
//! stored **in reverse time order**: `add_trajectory` walks it from its last step to its
//! first, so a trajectory's first row is its last step (`terminal_discounts` = gamma) and
//! its last row its first step (gamma^L). The file has no trajectory ids and no write
//! pointer (a loader sets the pointer to the row count), so this importer finds the
//! trajectories from `terminal_discounts` (gamma on the first row of each, one more factor
//! of gamma on each row after it) and checks them against the other fields: `next_obs` of
//! a row is `obs` of the row before it, `terminal_obs` is the last step's `next_obs`,
//! `mc_rewards` agrees with the rewards, `terminals` is set only on a last step. A buffer
//! whose ring wrapped around (first row not a last step) is rejected.
//!
//! The output is the project's [`TaskData`], built with [`TaskData::push`] trajectory by
//! trajectory in time order, so `mc_return`, `terminal_obs`, `terminal_discount` (0 after a
//! termination, unlike the authors' field) and `next_obs` are derived as for collected data.
//! A trajectory counts as terminated when `terminals` is set on its last step and it is
//! shorter than an episode ([`EPISODE_LEN`]): a flag on step 200 is the time limit (the
//! authors' data sets it there too), so such a trajectory is bootstrapped.
//!
//! What the file does not say is filled in like this: `train_step` is the transition's
//! index in collection order (0, 1, ..., N-1: the environment steps before it, which equals
//! the agent's update count only for an agent that made one update per step from the
//! start; the authors' files record no update counts); `algo` = "hdf5-import", `mode` =
//! "per-task", `seed` = 0, `task_params` = none (the authors' task k need not be this
//! project's task k: their Cheetah-Dir task 0 is direction -1, and their Ant-Dir and
//! Walker-Params tasks are numpy draws this project does not reproduce); `gamma` is the
//! file's `discount_factor`.

use std::path::{Path, PathBuf};

use hdf5_metno as h5;
use macaw_core::batch::Trajectory;

use super::format::{task_path, write_task_data, DataMeta, TaskData, MAX_EXACT};
use super::DataError;
use crate::envs::{EnvName, EPISODE_LEN};

/// The datasets an authors' buffer file must hold.
pub const DATASETS: [&str; 9] = [
    "obs",
    "actions",
    "rewards",
    "next_obs",
    "terminals",
    "mc_rewards",
    "terminal_obs",
    "terminal_discounts",
    "discount_factor",
];

/// `algo` in the metadata of imported files.
pub const IMPORT_ALGO: &str = "hdf5-import";

/// Relative tolerance for `terminal_discounts` (stored as f32 powers of gamma).
const DISCOUNT_RTOL: f64 = 1e-5;
/// Tolerance for copies of the same observation (relative to 1 + |value|).
const OBS_TOL: f32 = 1e-5;
/// Tolerance for `mc_rewards`, relative to 1 + the discounted sum of |r|.
const RETURN_TOL: f64 = 1e-4;

/// The fields of an authors' file, as read and checked for shape and finiteness.
struct Raw {
    n: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<bool>,
    mc_rewards: Vec<f32>,
    terminal_obs: Vec<f32>,
    terminal_discounts: Vec<f32>,
    gamma: f64,
}

/// Rows `[start, start + len)` of the file: one trajectory, last step first.
#[derive(Clone, Copy, Debug)]
struct Block {
    start: usize,
    len: usize,
}

/// Reads and checks one authors' buffer file as the data of task `task` of `env`.
///
/// Errors name the file, the dataset and, for values, the row: a missing or unreadable
/// file, a file that is not (or no longer, when truncated) HDF5, a missing dataset, shapes
/// that do not fit `env` or each other, NaN or infinite values, and rows that do not form
/// trajectories in the authors' reverse order.
pub fn read_authors_buffer(path: &Path, env: EnvName, task: usize) -> Result<TaskData, DataError> {
    env.check_task(task)?;
    let raw = read_raw(path, env)?;
    let blocks = split_trajectories(path, &raw)?;
    // No task parameters: the authors' task k need not be this project's task k.
    let meta = DataMeta::new(env, task, raw.gamma, IMPORT_ALGO, "per-task", 0);
    let mut data = TaskData::new(meta);
    let (o, a) = (env.obs_dim(), env.act_dim());
    let mut index = 0u64;
    for b in &blocks {
        check_trajectory(path, env, &raw, *b)?;
        // Time step t of the trajectory is file row start + len - 1 - t.
        let row = |t: usize| b.start + b.len - 1 - t;
        let traj = Trajectory {
            obs: (0..b.len)
                .map(|t| raw.obs[row(t) * o..(row(t) + 1) * o].to_vec())
                .collect(),
            actions: (0..b.len)
                .map(|t| raw.actions[row(t) * a..(row(t) + 1) * a].to_vec())
                .collect(),
            rewards: (0..b.len).map(|t| raw.rewards[row(t)]).collect(),
            last_obs: raw.next_obs[b.start * o..(b.start + 1) * o].to_vec(),
            terminated: terminated(&raw, *b),
        };
        let steps: Vec<u64> = (index..index + b.len as u64).collect();
        index += b.len as u64;
        data.push(&traj, &steps)
            .map_err(|e| invalid(path, e.to_string()))?;
    }
    Ok(data)
}

/// Imports one authors' buffer file: reads it with [`read_authors_buffer`] and writes
/// `out/<env>/task-<task>.safetensors` atomically (temporary file, then rename; nothing is
/// written when the input is bad). Returns the path written and the data.
pub fn import_hdf5(
    input: &Path,
    env: EnvName,
    task: usize,
    out: &Path,
) -> Result<(PathBuf, TaskData), DataError> {
    let data = read_authors_buffer(input, env, task)?;
    let path = task_path(out, env, task);
    write_task_data(&path, &data)?;
    Ok((path, data))
}

/// `native data import-hdf5`: imports and prints a one-line summary.
pub fn import_command(
    input: &Path,
    env: EnvName,
    task: usize,
    out: &Path,
) -> Result<(), DataError> {
    let (path, data) = import_hdf5(input, env, task, out)?;
    let terminated = data.buffer.terminals.iter().filter(|&&t| t == 1.0).count();
    println!(
        "{}: {} transitions in {} trajectories ({} terminated), gamma {} -> {}",
        input.display(),
        data.len(),
        data.trajectories(),
        terminated,
        data.meta.gamma,
        path.display()
    );
    Ok(())
}

fn invalid(path: &Path, message: String) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        message,
    }
}

/// Whether a trajectory ended by termination: `terminals` on its last step (its first row)
/// before the episode's time limit; a flag on the last step of a full episode is the limit.
fn terminated(raw: &Raw, b: Block) -> bool {
    raw.terminals[b.start] && b.len < EPISODE_LEN
}

/// Whether a family has a termination rule.
fn can_terminate(env: EnvName) -> bool {
    matches!(env, EnvName::AntDir | EnvName::WalkerParams)
}

/// The families whose observation (or action) size is `size`, for error hints.
fn families_with(size: usize, dim: fn(EnvName) -> usize) -> String {
    let names: Vec<&str> = EnvName::ALL
        .iter()
        .filter(|&&e| dim(e) == size)
        .map(|e| e.as_str())
        .collect();
    if names.is_empty() {
        "no family has that size".into()
    } else {
        format!("that is the size of {}", names.join(", "))
    }
}

fn read_raw(path: &Path, env: EnvName) -> Result<Raw, DataError> {
    std::fs::metadata(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = h5::File::open(path).map_err(|e| {
        invalid(
            path,
            format!("cannot read it as HDF5 (truncated or not an HDF5 file?): {e}"),
        )
    })?;
    let (o, a) = (env.obs_dim(), env.act_dim());
    let obs = read_matrix(path, &file, "obs", None)?;
    let n = obs.rows;
    if obs.cols != o {
        return Err(invalid(
            path,
            format!(
                "'obs' has {} columns, but {env} observations have {o} ({}; wrong --env?)",
                obs.cols,
                families_with(obs.cols, EnvName::obs_dim)
            ),
        ));
    }
    let actions = read_matrix(path, &file, "actions", Some(n))?;
    if actions.cols != a {
        return Err(invalid(
            path,
            format!(
                "'actions' has {} columns, but {env} actions have {a} ({}; wrong --env?)",
                actions.cols,
                families_with(actions.cols, EnvName::act_dim)
            ),
        ));
    }
    let obs_like = |name: &str| -> Result<Vec<f32>, DataError> {
        let m = read_matrix(path, &file, name, Some(n))?;
        if m.cols != o {
            return Err(invalid(
                path,
                format!("'{name}' has {} columns, 'obs' has {o}", m.cols),
            ));
        }
        Ok(m.data)
    };
    let next_obs = obs_like("next_obs")?;
    let terminal_obs = obs_like("terminal_obs")?;
    let rewards = read_column(path, &file, "rewards", n)?;
    let mc_rewards = read_column(path, &file, "mc_rewards", n)?;
    let terminal_discounts = read_column(path, &file, "terminal_discounts", n)?;
    let terminals = read_flags(path, &file, "terminals", n)?;
    let gamma = read_gamma(path, &file)?;
    if n == 0 {
        return Err(invalid(path, "the buffer holds no transitions".into()));
    }
    if n as u64 >= MAX_EXACT {
        return Err(invalid(
            path,
            format!("{n} transitions: a task file holds fewer than {MAX_EXACT}"),
        ));
    }
    Ok(Raw {
        n,
        obs: obs.data,
        actions: actions.data,
        rewards,
        next_obs,
        terminals,
        mc_rewards,
        terminal_obs,
        terminal_discounts,
        gamma,
    })
}

fn dataset(path: &Path, file: &h5::File, name: &str) -> Result<h5::Dataset, DataError> {
    if !file.link_exists(name) {
        return Err(invalid(
            path,
            format!(
                "dataset '{name}' is missing (the authors' buffers hold {})",
                DATASETS.join(", ")
            ),
        ));
    }
    file.dataset(name)
        .map_err(|e| invalid(path, format!("cannot open dataset '{name}': {e}")))
}

/// Reads a float dataset as f32 (f64 data must fit f32) and rejects NaN and infinities,
/// naming the row and, for matrices, the column.
fn read_floats(
    path: &Path,
    ds: &h5::Dataset,
    name: &str,
    cols: usize,
) -> Result<Vec<f32>, DataError> {
    use h5::types::{FloatSize, TypeDescriptor as TD};
    let read_err = |e: h5::Error| invalid(path, format!("cannot read '{name}': {e}"));
    let dtype = ds
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(read_err)?;
    let data: Vec<f32> = match dtype {
        TD::Float(FloatSize::U4) => ds.read_raw::<f32>().map_err(read_err)?,
        TD::Float(FloatSize::U8) => ds
            .read_raw::<f64>()
            .map_err(read_err)?
            .into_iter()
            .map(|x| x as f32) // out of f32's range becomes infinite, rejected below
            .collect(),
        other => {
            return Err(invalid(
                path,
                format!("'{name}' holds {other}, expected 32- or 64-bit floats"),
            ))
        }
    };
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        let what = if data[i].is_nan() {
            "NaN".to_string()
        } else {
            "an infinite value (or one too large for f32)".to_string()
        };
        let at = if cols > 1 {
            format!("row {}, column {}", i / cols, i % cols)
        } else {
            format!("row {i}")
        };
        return Err(invalid(path, format!("'{name}' has {what} at {at}")));
    }
    Ok(data)
}

/// The most columns a dataset of the authors' buffers may have (Meta-World's observations
/// have 39).
const MAX_COLUMNS: usize = 4_096;

struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

/// A `[rows, cols]` float dataset; `rows` must equal `expect_rows` when given.
fn read_matrix(
    path: &Path,
    file: &h5::File,
    name: &str,
    expect_rows: Option<usize>,
) -> Result<Matrix, DataError> {
    let ds = dataset(path, file, name)?;
    let shape = ds.shape();
    let [rows, cols] = shape[..] else {
        return Err(invalid(
            path,
            format!("'{name}' has shape {shape:?}, expected [rows, columns]"),
        ));
    };
    if let Some(n) = expect_rows.filter(|&n| n != rows) {
        return Err(invalid(
            path,
            format!("'{name}' has {rows} rows, 'obs' has {n}"),
        ));
    }
    // The shape is checked before the dataset is read, so a huge one is refused without
    // reading (or allocating) it.
    if rows as u64 >= MAX_EXACT || cols > MAX_COLUMNS {
        return Err(invalid(
            path,
            format!(
                "'{name}' has shape [{rows}, {cols}]: a task file holds fewer than {MAX_EXACT} \
                 transitions of at most {MAX_COLUMNS} numbers each"
            ),
        ));
    }
    let data = read_floats(path, &ds, name, cols)?;
    Ok(Matrix { rows, cols, data })
}

/// Checks that a per-transition dataset has shape `[n]` or `[n, 1]` (the authors' form).
fn check_column_shape(
    path: &Path,
    ds: &h5::Dataset,
    name: &str,
    n: usize,
) -> Result<(), DataError> {
    let shape = ds.shape();
    let rows = match shape[..] {
        [r] | [r, 1] => r,
        _ => {
            return Err(invalid(
                path,
                format!("'{name}' has shape {shape:?}, expected [{n}, 1] or [{n}]"),
            ))
        }
    };
    if rows != n {
        return Err(invalid(
            path,
            format!("'{name}' has {rows} rows, 'obs' has {n}"),
        ));
    }
    Ok(())
}

fn read_column(path: &Path, file: &h5::File, name: &str, n: usize) -> Result<Vec<f32>, DataError> {
    let ds = dataset(path, file, name)?;
    check_column_shape(path, &ds, name, n)?;
    read_floats(path, &ds, name, 1)
}

/// `terminals`: h5py's bool (an enum FALSE/TRUE), or integers / floats that are 0 or 1.
fn read_flags(path: &Path, file: &h5::File, name: &str, n: usize) -> Result<Vec<bool>, DataError> {
    use h5::types::TypeDescriptor as TD;
    let ds = dataset(path, file, name)?;
    check_column_shape(path, &ds, name, n)?;
    let read_err = |e: h5::Error| invalid(path, format!("cannot read '{name}': {e}"));
    let dtype = ds
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(read_err)?;
    let values: Vec<f64> = match dtype {
        TD::Boolean => return ds.read_raw::<bool>().map_err(read_err),
        TD::Integer(_) | TD::Unsigned(_) => ds
            .read_raw::<i64>()
            .map_err(read_err)?
            .into_iter()
            .map(|x| x as f64)
            .collect(),
        TD::Float(_) => ds.read_raw::<f64>().map_err(read_err)?,
        other => {
            return Err(invalid(
                path,
                format!("'{name}' holds {other}, expected booleans"),
            ))
        }
    };
    values
        .iter()
        .enumerate()
        .map(|(i, &v)| match v {
            0.0 => Ok(false),
            1.0 => Ok(true),
            _ => Err(invalid(
                path,
                format!("'{name}' is {v} at row {i}, expected 0 or 1"),
            )),
        })
        .collect()
}

fn read_gamma(path: &Path, file: &h5::File) -> Result<f64, DataError> {
    let name = "discount_factor";
    let ds = dataset(path, file, name)?;
    if ds.size() != 1 {
        return Err(invalid(
            path,
            format!("'{name}' has shape {:?}, expected a scalar", ds.shape()),
        ));
    }
    let gamma = ds
        .read_raw::<f64>()
        .map_err(|e| invalid(path, format!("cannot read '{name}': {e}")))?[0];
    if !(gamma > 0.0 && gamma < 1.0) {
        return Err(invalid(
            path,
            format!("'{name}' is {gamma}, expected a number in (0, 1)"),
        ));
    }
    Ok(gamma)
}

fn close_rel(x: f64, target: f64) -> bool {
    (x - target).abs() <= DISCOUNT_RTOL * target
}

/// Finds the trajectories from `terminal_discounts`: gamma on the first row of each (its
/// last step), gamma^(j+1) on its j-th row after that.
fn split_trajectories(path: &Path, raw: &Raw) -> Result<Vec<Block>, DataError> {
    let g = raw.gamma;
    let mut blocks: Vec<Block> = Vec::new();
    for (i, &stored) in raw.terminal_discounts.iter().enumerate() {
        let d = f64::from(stored);
        if let Some(b) = blocks.last_mut() {
            let next = g.powi(b.len as i32 + 1);
            if close_rel(d, next) {
                b.len += 1;
                continue;
            }
            if close_rel(d, g) {
                blocks.push(Block { start: i, len: 1 });
                continue;
            }
            return Err(invalid(
                path,
                format!(
                    "'terminal_discounts' is {stored} at row {i}: expected {} (gamma^{}, \
                     continuing the trajectory that starts at row {}, stored last step first) \
                     or {g} (gamma: the last step of the next trajectory)",
                    next as f32,
                    b.len + 1,
                    b.start
                ),
            ));
        }
        if !close_rel(d, g) {
            return Err(invalid(
                path,
                format!(
                    "'terminal_discounts' is {stored} at row 0, expected gamma = {g}: the authors' \
                     buffers store each trajectory last step first, so row 0 is a last step \
                     (a buffer whose ring wrapped around cannot be imported)"
                ),
            ));
        }
        blocks.push(Block { start: 0, len: 1 });
    }
    debug_assert_eq!(blocks.iter().map(|b| b.len).sum::<usize>(), raw.n);
    Ok(blocks)
}

fn rows_close(x: &[f32], y: &[f32]) -> bool {
    x.iter()
        .zip(y)
        .all(|(a, b)| (a - b).abs() <= OBS_TOL * (1.0 + b.abs()))
}

/// Checks one trajectory's rows against the authors' layout and against `env`.
fn check_trajectory(path: &Path, env: EnvName, raw: &Raw, b: Block) -> Result<(), DataError> {
    let o = env.obs_dim();
    let obs = |r: usize| &raw.obs[r * o..(r + 1) * o];
    let next_obs = |r: usize| &raw.next_obs[r * o..(r + 1) * o];
    let terminal_obs = |r: usize| &raw.terminal_obs[r * o..(r + 1) * o];
    let end = b.start + b.len;
    let rows = format!("rows {}-{}", b.start, end - 1);
    if b.len > EPISODE_LEN {
        return Err(invalid(
            path,
            format!(
                "the trajectory at {rows} has {} steps, more than the {EPISODE_LEN} of a {env} \
                 episode (wrong --env, or trajectories not separable)",
                b.len
            ),
        ));
    }
    if terminated(raw, b) && !can_terminate(env) {
        return Err(invalid(
            path,
            format!(
                "the trajectory at {rows} terminates after {} steps, but {env} has no \
                 termination (wrong --env?)",
                b.len
            ),
        ));
    }
    let (g, mut ret, mut abs) = (raw.gamma, 0.0f64, 0.0f64);
    for r in b.start..end {
        if r > b.start && raw.terminals[r] {
            return Err(invalid(
                path,
                format!(
                    "'terminals' is set at row {r}, which is not the last step of the \
                     trajectory at {rows}"
                ),
            ));
        }
        if r > b.start && !rows_close(next_obs(r), obs(r - 1)) {
            return Err(invalid(
                path,
                format!(
                    "'next_obs' at row {r} is not 'obs' at row {}: in the authors' reverse order \
                     row {} is the step after row {r}",
                    r - 1,
                    r - 1
                ),
            ));
        }
        if !rows_close(terminal_obs(r), next_obs(b.start)) {
            return Err(invalid(
                path,
                format!(
                    "'terminal_obs' at row {r} is not the trajectory's last 'next_obs' (row {})",
                    b.start
                ),
            ));
        }
        let rew = f64::from(raw.rewards[r]);
        ret = rew + g * ret;
        abs = rew.abs() + g * abs;
        let stored = f64::from(raw.mc_rewards[r]);
        if (stored - ret).abs() > RETURN_TOL * (1.0 + abs) {
            return Err(invalid(
                path,
                format!(
                    "'mc_rewards' is {} at row {r}, but the rewards of the trajectory at \
                     {rows} (read last step first) give {}",
                    raw.mc_rewards[r], ret as f32
                ),
            ));
        }
    }
    Ok(())
}
