//! Task minibatches for the host engine: their values in host memory ([`HostTasks`], from
//! [`crate::batch::HostBatch`]es or a [`crate::batch::TaskBatch`]) and as constants on a graph's tape
//! ([`BatchVars`]). The twin of [`crate::batch`]'s `TaskBatch`.

use super::graph::Graph;
use super::kernels::Real;
use super::tape::{Arr, Var};

/// One task minibatch on the tape: `[T, N, ...]` constants.
#[derive(Clone, Copy, Debug)]
pub struct BatchVars {
    /// `[T, N, obs]`.
    pub obs: Var,
    /// `[T, N, act]`.
    pub actions: Var,
    /// `[T, N, 1]`.
    pub mc_return: Var,
    /// `[T, N, obs]`.
    pub terminal_obs: Var,
    /// `[T, N, 1]`.
    pub terminal_discount: Var,
}

/// Host values of a task minibatch, `[T, N, ...]` row-major.
#[derive(Clone, Debug)]
pub struct HostTasks<R: Real> {
    /// Tasks T.
    pub tasks: usize,
    /// Transitions per task N.
    pub len: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// `[T, N, obs]`.
    pub obs: Vec<R>,
    /// `[T, N, act]`.
    pub actions: Vec<R>,
    /// `[T, N]`.
    pub mc_return: Vec<R>,
    /// `[T, N, obs]`.
    pub terminal_obs: Vec<R>,
    /// `[T, N]`.
    pub terminal_discount: Vec<R>,
}

impl HostTasks<f32> {
    /// The batches of several tasks (equal sizes) side by side.
    pub fn from_batches(
        batches: &[crate::batch::HostBatch],
    ) -> Result<Self, crate::error::MacawError> {
        let first = batches
            .first()
            .ok_or_else(|| crate::error::MacawError::Data("no task batches".into()))?;
        let mut out = Self {
            tasks: batches.len(),
            len: first.len,
            obs_dim: first.obs_dim,
            act_dim: first.act_dim,
            obs: Vec::new(),
            actions: Vec::new(),
            mc_return: Vec::new(),
            terminal_obs: Vec::new(),
            terminal_discount: Vec::new(),
        };
        for b in batches {
            b.validate()?;
            if (b.len, b.obs_dim, b.act_dim) != (first.len, first.obs_dim, first.act_dim) {
                return Err(crate::error::MacawError::Data(format!(
                    "task batches differ in size: {}x{}/{} and {}x{}/{}",
                    first.len, first.obs_dim, first.act_dim, b.len, b.obs_dim, b.act_dim
                )));
            }
            out.obs.extend_from_slice(&b.obs);
            out.actions.extend_from_slice(&b.actions);
            out.mc_return.extend_from_slice(&b.mc_return);
            out.terminal_obs.extend_from_slice(&b.terminal_obs);
            out.terminal_discount
                .extend_from_slice(&b.terminal_discount);
        }
        Ok(out)
    }
}

impl HostTasks<f32> {
    /// The values of a batch of tensors.
    pub fn from_task_batch<B: burn::tensor::backend::Backend>(
        b: &crate::batch::TaskBatch<B>,
    ) -> Self {
        let host = |t: &burn::tensor::Tensor<B, 3>| -> Vec<f32> {
            t.clone()
                .into_data()
                .convert::<f32>()
                .to_vec()
                .expect("f32 values")
        };
        let [tasks, len, obs_dim] = b.obs.dims();
        Self {
            tasks,
            len,
            obs_dim,
            act_dim: b.actions.dims()[2],
            obs: host(&b.obs),
            actions: host(&b.actions),
            mc_return: host(&b.mc_return),
            terminal_obs: host(&b.terminal_obs),
            terminal_discount: host(&b.terminal_discount),
        }
    }
}

impl<R: Real> HostTasks<R> {
    /// The same values in another precision.
    pub fn convert<S: Real>(&self) -> HostTasks<S> {
        let c = |v: &[R]| v.iter().map(|x| S::from_f64(x.to_f64())).collect();
        HostTasks {
            tasks: self.tasks,
            len: self.len,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            obs: c(&self.obs),
            actions: c(&self.actions),
            mc_return: c(&self.mc_return),
            terminal_obs: c(&self.terminal_obs),
            terminal_discount: c(&self.terminal_discount),
        }
    }
}

impl<'a, R: Real> Graph<'a, R> {
    /// A task minibatch as constants.
    pub fn batch(&mut self, b: &'a HostTasks<R>) -> BatchVars {
        let (t, n) = (b.tasks, b.len);
        let mut c = |v: &'a [R], w: usize| self.tape.leaf(Arr::borrowed([t, n, w], v), false);
        BatchVars {
            obs: c(&b.obs, b.obs_dim),
            actions: c(&b.actions, b.act_dim),
            mc_return: c(&b.mc_return, 1),
            terminal_obs: c(&b.terminal_obs, b.obs_dim),
            terminal_discount: c(&b.terminal_discount, 1),
        }
    }
}
