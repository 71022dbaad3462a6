//! Offline transitions of one task, the derived fields MACAW needs (Monte-Carlo returns,
//! terminal observations and discounts), and batches of several tasks as tensors.

use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;

use crate::error::MacawError;

/// One trajectory as recorded by a behaviour policy.
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    /// Observations s_0 .. s_{L-1}, each of the observation size.
    pub obs: Vec<Vec<f32>>,
    /// Actions a_0 .. a_{L-1}.
    pub actions: Vec<Vec<f32>>,
    /// Rewards r_0 .. r_{L-1}.
    pub rewards: Vec<f32>,
    /// Observation after the last step, s_L.
    pub last_obs: Vec<f32>,
    /// Whether the episode ended by termination (the value after it is zero) rather than by
    /// the time limit (the value after it is bootstrapped).
    pub terminated: bool,
}

/// The transitions of one task, flat and row-major, with MACAW's derived fields.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TaskBuffer {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// `[n, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[n, act_dim]`.
    pub actions: Vec<f32>,
    /// `[n]`.
    pub rewards: Vec<f32>,
    /// `[n, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// `[n]`: 1 where the transition ended the episode by termination.
    pub terminals: Vec<f32>,
    /// `[n]`: sum_{i >= t} gamma^(i - t) r_i within the trajectory.
    pub mc_return: Vec<f32>,
    /// `[n, obs_dim]`: the trajectory's last observation s_L.
    pub terminal_obs: Vec<f32>,
    /// `[n]`: gamma^(L - t), or 0 when the trajectory terminated.
    pub terminal_discount: Vec<f32>,
}

impl TaskBuffer {
    /// An empty buffer.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Default::default()
        }
    }

    /// A batch as a buffer whose transitions `0..batch.len`, gathered in order, are the batch
    /// again: what adapting on exactly that batch needs. Rewards and next observations,
    /// which adaptation does not read, are zeros and the terminal observations.
    pub fn from_batch(batch: &HostBatch) -> Self {
        Self {
            obs_dim: batch.obs_dim,
            act_dim: batch.act_dim,
            obs: batch.obs.clone(),
            actions: batch.actions.clone(),
            rewards: vec![0.0; batch.len],
            next_obs: batch.terminal_obs.clone(),
            terminals: vec![0.0; batch.len],
            mc_return: batch.mc_return.clone(),
            terminal_obs: batch.terminal_obs.clone(),
            terminal_discount: batch.terminal_discount.clone(),
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether there are no transitions.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Appends a trajectory and computes its derived fields.
    pub fn push(&mut self, traj: &Trajectory, gamma: f64) -> Result<(), MacawError> {
        let l = traj.rewards.len();
        let bad = |what: String| Err(MacawError::Data(what));
        if l == 0 {
            return bad("empty trajectory".into());
        }
        if !(gamma > 0.0 && gamma <= 1.0) {
            return Err(MacawError::Config(format!(
                "the discount gamma must be in (0, 1], got {gamma}"
            )));
        }
        if traj.obs.len() != l || traj.actions.len() != l {
            return bad(format!(
                "trajectory has {} observations, {} actions, {} rewards",
                traj.obs.len(),
                traj.actions.len(),
                l
            ));
        }
        if traj
            .obs
            .iter()
            .chain([&traj.last_obs])
            .any(|o| o.len() != self.obs_dim)
        {
            return bad(format!("an observation is not of size {}", self.obs_dim));
        }
        if traj.actions.iter().any(|a| a.len() != self.act_dim) {
            return bad(format!("an action is not of size {}", self.act_dim));
        }
        let finite = traj
            .obs
            .iter()
            .chain(&traj.actions)
            .flatten()
            .chain(&traj.rewards)
            .chain(&traj.last_obs)
            .all(|v| v.is_finite());
        if !finite {
            return bad("trajectory contains NaN or infinite values".into());
        }
        let mut ret = vec![0.0f64; l];
        let mut acc = 0.0f64;
        for t in (0..l).rev() {
            acc = traj.rewards[t] as f64 + gamma * acc;
            ret[t] = acc;
        }
        for (t, ret_t) in ret.iter().enumerate() {
            self.obs.extend(&traj.obs[t]);
            self.actions.extend(&traj.actions[t]);
            self.rewards.push(traj.rewards[t]);
            self.next_obs.extend(if t + 1 < l {
                &traj.obs[t + 1]
            } else {
                &traj.last_obs
            });
            self.terminals.push(if t + 1 == l && traj.terminated {
                1.0
            } else {
                0.0
            });
            self.mc_return.push(*ret_t as f32);
            self.terminal_obs.extend(&traj.last_obs);
            let disc = if traj.terminated {
                0.0
            } else {
                gamma.powi((l - t) as i32)
            };
            self.terminal_discount.push(disc as f32);
        }
        Ok(())
    }

    /// Indices of `n` contiguous transitions from a random start (wrapping around).
    pub(crate) fn contiguous_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        let start = rng.random_range(0..self.len());
        (0..n).map(|i| (start + i) % self.len()).collect()
    }

    /// Indices of `n` transitions drawn uniformly with replacement.
    pub fn uniform_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        (0..n).map(|_| rng.random_range(0..self.len())).collect()
    }

    /// The transitions at `idx`.
    pub fn gather(&self, idx: &[usize]) -> HostBatch {
        gather_rows(
            self.obs_dim,
            self.act_dim,
            [
                &self.obs,
                &self.actions,
                &self.mc_return,
                &self.terminal_obs,
                &self.terminal_discount,
            ],
            idx,
        )
    }
}

/// Rows `idx` of the five batch fields (obs, actions, mc_return, terminal_obs,
/// terminal_discount; rows of obs, act, 1, obs and 1 values) as a batch.
fn gather_rows(obs_dim: usize, act_dim: usize, fields: [&[f32]; 5], idx: &[usize]) -> HostBatch {
    let widths = [obs_dim, act_dim, 1, obs_dim, 1];
    let [obs, actions, mc_return, terminal_obs, terminal_discount] = std::array::from_fn(|k| {
        let w = widths[k];
        idx.iter()
            .flat_map(|&i| fields[k][i * w..(i + 1) * w].iter().copied())
            .collect::<Vec<f32>>()
    });
    HostBatch {
        obs_dim,
        act_dim,
        len: idx.len(),
        obs,
        actions,
        mc_return,
        terminal_obs,
        terminal_discount,
    }
}

/// The fields of a batch of one task that the losses read, in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct HostBatch {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Number of transitions.
    pub len: usize,
    /// `[len, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[len, act_dim]`.
    pub actions: Vec<f32>,
    /// `[len]`.
    pub mc_return: Vec<f32>,
    /// `[len, obs_dim]`.
    pub terminal_obs: Vec<f32>,
    /// `[len]`.
    pub terminal_discount: Vec<f32>,
}

/// The fields of a batch that the losses read, in file order.
pub(crate) const BATCH_FIELDS: [&str; 5] = [
    "obs",
    "actions",
    "mc_return",
    "terminal_obs",
    "terminal_discount",
];

impl HostBatch {
    /// The batch as a one-task batch file: `obs` `[n, obs]`, `actions` `[n, act]`,
    /// `mc_return` `[n]`, `terminal_obs` `[n, obs]`, `terminal_discount` `[n]` (f32).
    pub fn to_tensor_file(&self) -> crate::tensor_file::TensorFile {
        let mut f = crate::tensor_file::TensorFile::default();
        let n = self.len;
        let shapes = [
            vec![n, self.obs_dim],
            vec![n, self.act_dim],
            vec![n],
            vec![n, self.obs_dim],
            vec![n],
        ];
        let data = [
            &self.obs,
            &self.actions,
            &self.mc_return,
            &self.terminal_obs,
            &self.terminal_discount,
        ];
        for ((name, shape), values) in BATCH_FIELDS.iter().zip(shapes).zip(data) {
            f.insert(*name, shape, values.clone());
        }
        f
    }

    /// The transitions at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> HostBatch {
        gather_rows(
            self.obs_dim,
            self.act_dim,
            [
                &self.obs,
                &self.actions,
                &self.mc_return,
                &self.terminal_obs,
                &self.terminal_discount,
            ],
            idx,
        )
    }

    /// Appends the transitions of `other` (same sizes).
    pub fn extend(&mut self, other: &HostBatch) -> Result<(), MacawError> {
        if (other.obs_dim, other.act_dim) != (self.obs_dim, self.act_dim) {
            return Err(MacawError::Data(format!(
                "cannot append a batch of sizes {}/{} to one of sizes {}/{}",
                other.obs_dim, other.act_dim, self.obs_dim, self.act_dim
            )));
        }
        self.len += other.len;
        self.obs.extend_from_slice(&other.obs);
        self.actions.extend_from_slice(&other.actions);
        self.mc_return.extend_from_slice(&other.mc_return);
        self.terminal_obs.extend_from_slice(&other.terminal_obs);
        self.terminal_discount
            .extend_from_slice(&other.terminal_discount);
        Ok(())
    }

    /// Checks sizes and values.
    pub fn validate(&self) -> Result<(), MacawError> {
        let (n, o, a) = (self.len, self.obs_dim, self.act_dim);
        let too_big = || {
            MacawError::Data(format!(
                "a batch of {n} transitions of sizes {o}/{a} does not fit in memory"
            ))
        };
        let (n_o, n_a) = (
            n.checked_mul(o).ok_or_else(too_big)?,
            n.checked_mul(a).ok_or_else(too_big)?,
        );
        let sizes = [
            ("obs", self.obs.len(), n_o),
            ("actions", self.actions.len(), n_a),
            ("mc_return", self.mc_return.len(), n),
            ("terminal_obs", self.terminal_obs.len(), n_o),
            ("terminal_discount", self.terminal_discount.len(), n),
        ];
        for (name, got, want) in sizes {
            if got != want {
                return Err(MacawError::Data(format!(
                    "batch field {name} has {got} values, expected {want}"
                )));
            }
        }
        let fields = [
            &self.obs,
            &self.actions,
            &self.mc_return,
            &self.terminal_obs,
            &self.terminal_discount,
        ];
        if fields.iter().any(|f| f.iter().any(|v| !v.is_finite())) {
            return Err(MacawError::Data(
                "batch contains NaN or infinite values".into(),
            ));
        }
        if n == 0 {
            return Err(MacawError::Data("batch is empty".into()));
        }
        // gamma^(L - t) or 0: a discount outside [0, 1] silently gives wrong value targets.
        if let Some((i, d)) = self
            .terminal_discount
            .iter()
            .enumerate()
            .find(|(_, d)| !(0.0..=1.0).contains(*d))
        {
            return Err(MacawError::Data(format!(
                "batch field terminal_discount must be in [0, 1], got {d} at index {i}"
            )));
        }
        Ok(())
    }
}

/// A batch of several tasks as tensors: `[T, N, ...]`.
#[derive(Clone, Debug)]
pub struct TaskBatch<B: Backend> {
    /// `[T, N, obs]`.
    pub obs: Tensor<B, 3>,
    /// `[T, N, act]`.
    pub actions: Tensor<B, 3>,
    /// `[T, N, 1]`.
    pub mc_return: Tensor<B, 3>,
    /// `[T, N, obs]`.
    pub terminal_obs: Tensor<B, 3>,
    /// `[T, N, 1]`.
    pub terminal_discount: Tensor<B, 3>,
}

impl<B: Backend> TaskBatch<B> {
    /// Stacks equally sized host batches (one per task).
    pub fn from_host(batches: &[HostBatch], device: &B::Device) -> Result<Self, MacawError> {
        let first = batches
            .first()
            .ok_or_else(|| MacawError::Data("no task in batch".into()))?;
        for b in batches {
            b.validate()?;
            if (b.len, b.obs_dim, b.act_dim) != (first.len, first.obs_dim, first.act_dim) {
                return Err(MacawError::Data("task batches differ in size".into()));
            }
        }
        let (t, n) = (batches.len(), first.len);
        let stack = |f: fn(&HostBatch) -> &Vec<f32>, w: usize| {
            let v: Vec<f32> = batches.iter().flat_map(|b| f(b).iter().copied()).collect();
            Tensor::<B, 3>::from_data(TensorData::new(v, [t, n, w]), device)
        };
        Ok(Self {
            obs: stack(|b| &b.obs, first.obs_dim),
            actions: stack(|b| &b.actions, first.act_dim),
            mc_return: stack(|b| &b.mc_return, 1),
            terminal_obs: stack(|b| &b.terminal_obs, first.obs_dim),
            terminal_discount: stack(|b| &b.terminal_discount, 1),
        })
    }

    /// Number of tasks.
    pub fn tasks(&self) -> usize {
        self.obs.dims()[0]
    }

    /// Moves the batch to another backend with the same primitive (e.g. into an autodiff graph).
    pub fn map<B2: Backend>(&self, f: impl Fn(Tensor<B, 3>) -> Tensor<B2, 3>) -> TaskBatch<B2> {
        TaskBatch {
            obs: f(self.obs.clone()),
            actions: f(self.actions.clone()),
            mc_return: f(self.mc_return.clone()),
            terminal_obs: f(self.terminal_obs.clone()),
            terminal_discount: f(self.terminal_discount.clone()),
        }
    }
}

/// Draws a meta-training minibatch: `tasks` distinct buffers, from each an inner batch of
/// `inner_n` contiguous transitions from a random start and an outer batch of `outer_n`
/// uniformly drawn transitions.
pub fn sample_meta_batch(
    buffers: &[TaskBuffer],
    tasks: usize,
    inner_n: usize,
    outer_n: usize,
    rng: &mut impl Rng,
) -> Result<MetaBatch, MacawError> {
    sample_meta_batch_split(buffers, buffers, tasks, inner_n, outer_n, rng)
}

/// [`sample_meta_batch`] with the inner (adaptation) batches drawn from other buffers than
/// the outer ones, one of each per task (the data-quality ablation adapts on a window of
/// each buffer and meta-trains on the whole buffer).
pub fn sample_meta_batch_split(
    inner_buffers: &[TaskBuffer],
    outer_buffers: &[TaskBuffer],
    tasks: usize,
    inner_n: usize,
    outer_n: usize,
    rng: &mut impl Rng,
) -> Result<MetaBatch, MacawError> {
    if inner_buffers.len() != outer_buffers.len() {
        return Err(MacawError::Config(format!(
            "{} inner buffers but {} outer buffers",
            inner_buffers.len(),
            outer_buffers.len()
        )));
    }
    if tasks > outer_buffers.len() {
        return Err(MacawError::Config(format!(
            "{tasks} tasks per step but only {} training buffers",
            outer_buffers.len()
        )));
    }
    for (kind, buffers) in [("inner", inner_buffers), ("outer", outer_buffers)] {
        if let Some(i) = buffers.iter().position(TaskBuffer::is_empty) {
            return Err(MacawError::Data(format!(
                "training buffer {i} ({kind}) is empty"
            )));
        }
    }
    let chosen = rand::seq::index::sample(rng, outer_buffers.len(), tasks).into_vec();
    let inner = chosen
        .iter()
        .map(|&i| inner_buffers[i].gather(&inner_buffers[i].contiguous_indices(inner_n, rng)))
        .collect();
    let outer = chosen
        .iter()
        .map(|&i| outer_buffers[i].gather(&outer_buffers[i].uniform_indices(outer_n, rng)))
        .collect();
    Ok(MetaBatch {
        tasks: chosen,
        inner,
        outer,
    })
}

/// A meta-training minibatch in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaBatch {
    /// Indices of the chosen buffers.
    pub tasks: Vec<usize>,
    /// Inner (adaptation) batch of each chosen task.
    pub inner: Vec<HostBatch>,
    /// Outer (meta-objective) batch of each chosen task.
    pub outer: Vec<HostBatch>,
}

/// Reads task `task` of a batch file (the one-task layout of [`HostBatch::to_tensor_file`],
/// or the inner batches of a conformance batch file, `inner.obs` `[T, n, obs]`, ...) for a
/// model of the given sizes, checking names, shapes and values. Other tensors are ignored.
pub fn read_batch_file(
    f: &crate::tensor_file::TensorFile,
    task: usize,
    obs_dim: usize,
    act_dim: usize,
) -> Result<HostBatch, MacawError> {
    let prefix = if f.tensors.contains_key("obs") {
        ""
    } else if f.tensors.contains_key("inner.obs") {
        "inner."
    } else {
        return Err(MacawError::Data(
            "batch file has neither `obs` nor `inner.obs`: not a batch file".into(),
        ));
    };
    let widths = [obs_dim, act_dim, 1, obs_dim, 1];
    let mut fields: Vec<Vec<f32>> = Vec::with_capacity(5);
    let mut len = None;
    for (field, width) in BATCH_FIELDS.iter().zip(widths) {
        let name = format!("{prefix}{field}");
        let t: &crate::tensor_file::HostTensor = f
            .tensors
            .get(&name)
            .ok_or_else(|| MacawError::Data(format!("batch file has no tensor {name}")))?;
        // Leading task axis for the conformance layout; the last axis is dropped for width 1.
        let (tasks, n, w) = match (prefix, t.shape.as_slice()) {
            ("", [n]) if width == 1 => (1, *n, 1),
            ("", [n, w]) => (1, *n, *w),
            (_, [tk, n]) if width == 1 && !prefix.is_empty() => (*tk, *n, 1),
            (_, [tk, n, w]) if !prefix.is_empty() => (*tk, *n, *w),
            (_, s) => {
                return Err(MacawError::Data(format!(
                    "batch file tensor {name} has shape {s:?}, which is not a batch field"
                )))
            }
        };
        if w != width {
            return Err(MacawError::Data(format!(
                "batch file tensor {name} has rows of {w} values, the model expects {width}"
            )));
        }
        if task >= tasks {
            return Err(MacawError::Data(format!(
                "batch file holds {tasks} task(s), task {task} was asked for"
            )));
        }
        if *len.get_or_insert(n) != n {
            return Err(MacawError::Data(format!(
                "batch file tensor {name} has {n} transitions, other fields differ"
            )));
        }
        let per_task = n * w;
        fields.push(t.data[task * per_task..(task + 1) * per_task].to_vec());
    }
    let mut it = fields.into_iter();
    let mut next = || it.next().expect("five fields");
    let batch = HostBatch {
        obs_dim,
        act_dim,
        len: len.unwrap_or(0),
        obs: next(),
        actions: next(),
        mc_return: next(),
        terminal_obs: next(),
        terminal_discount: next(),
    };
    batch.validate()?;
    Ok(batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize) -> HostBatch {
        HostBatch {
            obs_dim: 2,
            act_dim: 1,
            len: n,
            obs: vec![0.1; 2 * n],
            actions: vec![0.2; n],
            mc_return: vec![1.0; n],
            terminal_obs: vec![0.3; 2 * n],
            terminal_discount: vec![0.5; n],
        }
    }

    /// A terminal discount outside [0, 1] (a discount of 50 once gave wrong value targets
    /// without a word) and sizes whose products overflow are errors.
    #[test]
    fn discounts_outside_the_unit_interval_and_overflowing_sizes_are_errors() {
        batch(3).validate().unwrap();
        let mut b = batch(3);
        b.terminal_discount = vec![0.0, 1.0, 0.99];
        b.validate().unwrap();
        for d in [50.0, 1.0001, -0.5] {
            let mut b = batch(3);
            b.terminal_discount[1] = d;
            let e = b.validate().unwrap_err().to_string();
            assert!(
                e.contains("terminal_discount must be in [0, 1]") && e.contains("index 1"),
                "{d}: {e}"
            );
        }
        let mut b = batch(3);
        b.obs_dim = usize::MAX / 2;
        let e = b.validate().unwrap_err().to_string();
        assert!(e.contains("does not fit"), "{e}");
    }

    #[test]
    fn a_discount_outside_the_unit_interval_is_refused_when_pushing() {
        let traj = Trajectory {
            obs: vec![vec![0.0]; 2],
            actions: vec![vec![0.0]; 2],
            rewards: vec![1.0, 1.0],
            last_obs: vec![0.0],
            terminated: false,
        };
        let mut buf = TaskBuffer::new(1, 1);
        for gamma in [0.0, 1.5, f64::NAN, -0.9] {
            let e = buf.push(&traj, gamma).unwrap_err().to_string();
            assert!(e.contains("gamma must be in (0, 1]"), "{gamma}: {e}");
        }
        assert!(buf.is_empty());
        buf.push(&traj, 1.0).unwrap();
        assert_eq!(buf.mc_return, vec![2.0, 1.0]);
    }
}
