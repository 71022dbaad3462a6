//! The multi-task baseline (MT+FT in the paper): one value function and one policy trained
//! with the same losses on the data of all training tasks at once, without meta-learning (no
//! inner loop), the task appended to the observation as a one-hot index. At test time the
//! task part is zero (the test task is unknown) and the networks are fine-tuned on the test
//! task's offline transitions.

use burn::backend::Autodiff;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::adapt::advantages;
use crate::batch::TaskBatch;
use crate::config::MacawConfig;
use crate::layout::ModelLayout;
use crate::losses;
use crate::meta::learning_rates;
use crate::nets::{policy_mean, MlpState, PolicyState};
use crate::optim::Adam;
use crate::params::Params;

/// Multi-task training state.
#[derive(Clone, Debug)]
pub struct MultiTaskLearner<B: Backend> {
    /// Tensor layout (the advantage head and step sizes are unused).
    pub layout: ModelLayout,
    /// Configuration (losses and learning rates).
    pub config: MacawConfig,
    /// Parameters.
    pub params: Params<B>,
    host: Vec<Vec<f32>>,
    /// Adam state (checkpointed with the parameters).
    pub optimizer: Adam,
}

/// Fine-tuning of the multi-task baseline on a test task (the paper's Table 4).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FineTuneConfig {
    /// Gradient steps on the test task's batch.
    pub steps: usize,
    /// Adam learning rate of the value function.
    pub value_lr: f64,
    /// Adam learning rate of the policy.
    pub policy_lr: f64,
}

/// Most fine-tuning steps on one test task.
pub const MAX_FINE_TUNE_STEPS: usize = 1_000_000;

impl FineTuneConfig {
    /// Checks the numbers: `steps` at most [`MAX_FINE_TUNE_STEPS`] (0 leaves the parameters
    /// as they are), the learning rates finite and non-negative (0 keeps that network fixed).
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        if self.steps > MAX_FINE_TUNE_STEPS {
            return Err(crate::error::MacawError::Config(format!(
                "fine_tune.steps must be at most {MAX_FINE_TUNE_STEPS}, got {}",
                self.steps
            )));
        }
        for (name, v) in [
            ("fine_tune.value_lr", self.value_lr),
            ("fine_tune.policy_lr", self.policy_lr),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(crate::error::MacawError::Config(format!(
                    "{name} must be non-negative and finite, got {v}"
                )));
            }
        }
        Ok(())
    }
}

impl Default for FineTuneConfig {
    fn default() -> Self {
        Self {
            steps: 20,
            value_lr: 1e-4,
            policy_lr: 1e-3,
        }
    }
}

/// The observations of a batch with a one-hot task index of `n_tasks` entries appended
/// (`task = None` appends zeros: the unknown test task).
pub fn with_task_one_hot(
    batch: &crate::batch::HostBatch,
    task: Option<usize>,
    n_tasks: usize,
) -> crate::batch::HostBatch {
    let pad = |obs: &[f32]| {
        obs.chunks(batch.obs_dim)
            .flat_map(|o| {
                let mut row = o.to_vec();
                row.extend((0..n_tasks).map(|i| if Some(i) == task { 1.0 } else { 0.0 }));
                row
            })
            .collect::<Vec<f32>>()
    };
    crate::batch::HostBatch {
        obs_dim: batch.obs_dim + n_tasks,
        obs: pad(&batch.obs),
        terminal_obs: pad(&batch.terminal_obs),
        ..batch.clone()
    }
}

impl<B: Backend> MultiTaskLearner<B> {
    /// A learner for these parameters.
    pub fn new(layout: ModelLayout, config: MacawConfig, params: Params<B>) -> Self {
        let lrs = learning_rates(&layout, &config);
        Self::with_learning_rates(layout, config, params, lrs)
    }

    /// Fine-tuning of trained parameters with the [`FineTuneConfig`] learning rates (fresh
    /// optimiser state).
    pub fn for_fine_tuning(
        layout: ModelLayout,
        config: MacawConfig,
        params: Params<B>,
        ft: &FineTuneConfig,
    ) -> Self {
        let lrs = layout
            .tensors
            .iter()
            .map(|t| match t.group {
                crate::layout::Group::Value => ft.value_lr,
                crate::layout::Group::Policy => ft.policy_lr,
                crate::layout::Group::Adaptation => 0.0,
            })
            .collect();
        Self::with_learning_rates(layout, config, params, lrs)
    }

    /// Continues training from a checkpoint's parameters and optimiser moments (the
    /// learning rates are this learner's own).
    pub fn resume(
        layout: ModelLayout,
        config: MacawConfig,
        params: Params<B>,
        moments: Adam,
    ) -> Self {
        let mut learner = Self::new(layout, config, params);
        learner.optimizer = Adam {
            lrs: learner.optimizer.lrs.clone(),
            config: learner.optimizer.config.clone(),
            ..moments
        };
        learner
    }

    fn with_learning_rates(
        layout: ModelLayout,
        config: MacawConfig,
        params: Params<B>,
        lrs: Vec<f64>,
    ) -> Self {
        let sizes: Vec<usize> = layout.tensors.iter().map(|t| t.numel()).collect();
        let optimizer = Adam::new(&sizes, lrs, config.outer.adam.clone());
        let host = params.to_host();
        Self {
            layout,
            config,
            params,
            host,
            optimizer,
        }
    }

    /// One step on a batch of several tasks: MC value regression plus AWR with advantages from
    /// the current value function, averaged over tasks. Returns the loss.
    pub fn step(&mut self, batch: &TaskBatch<B>) -> f64 {
        let (value, policy) = self.step_losses(batch);
        value + policy
    }

    /// Replaces the parameters (keeping the optimiser's moments): how two learners that
    /// update different groups hand the networks to each other.
    pub fn set_params(&mut self, params: Params<B>) {
        self.host = params.to_host();
        self.params = params;
    }

    /// [`Self::step`], returning the value and policy losses (means over tasks) separately.
    pub fn step_losses(&mut self, batch: &TaskBatch<B>) -> (f64, f64) {
        let leaves = Params::<Autodiff<B>>::leaves(&self.params);
        let b = batch.map(Tensor::<Autodiff<B>, 3>::from_inner);
        let value = MlpState::initial(&self.layout.value, &leaves).thetas();
        let v = crate::nets::value(&self.layout, &value, b.obs.clone());
        let value_loss = losses::mse(v, b.mc_return.clone());
        let adv = advantages(&self.layout, &value, &b);
        let weights = losses::awr_weights(adv, &self.config.loss);
        let body = PolicyState::initial(&self.layout, &leaves).body.thetas();
        let (mean, _) = policy_mean(&self.layout, &body, b.obs.clone());
        let policy_loss = losses::awr(mean, b.actions.clone(), weights, &self.config.loss);
        let n = batch.tasks() as f64;
        let (value_sum, policy_sum) = (value_loss.sum(), policy_loss.sum());
        let report = (
            crate::params::scalar(value_sum.clone().inner()) / n,
            crate::params::scalar(policy_sum.clone().inner()) / n,
        );
        let total = (value_sum + policy_sum).div_scalar(n);
        let grads = leaves.grads(&total.backward());
        self.optimizer.update(&mut self.host, &grads.into_host());
        self.params = Params::from_host(&self.layout, &self.host, &batch.obs.device());
        report
    }
}

/// Fine-tunes trained multi-task parameters on one test task's batch (its observations
/// already padded with the zero task part), `ft.steps` full-batch Adam steps from a fresh
/// optimiser, and returns the fine-tuned parameters.
pub fn fine_tune<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    batch: &crate::batch::HostBatch,
    ft: &FineTuneConfig,
    device: &B::Device,
) -> Result<Params<B>, crate::error::MacawError> {
    config.validate()?;
    ft.validate()?;
    let tb = TaskBatch::<B>::from_host(std::slice::from_ref(batch), device)?;
    let mut learner =
        MultiTaskLearner::for_fine_tuning(layout.clone(), config.clone(), params.clone(), ft);
    for step in 0..ft.steps {
        let loss = learner.step(&tb);
        if !loss.is_finite() {
            return Err(crate::error::MacawError::NonFinite(format!(
                "fine-tuning loss is not finite at step {}",
                step + 1
            )));
        }
    }
    Ok(learner.params)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fine_tune_config_numbers_are_checked_by_name() {
        FineTuneConfig::default().validate().unwrap();
        let zero = FineTuneConfig {
            steps: 0,
            value_lr: 0.0,
            policy_lr: 0.0,
        };
        zero.validate().unwrap();
        let cases = [
            (
                FineTuneConfig {
                    steps: MAX_FINE_TUNE_STEPS + 1,
                    ..Default::default()
                },
                "fine_tune.steps",
            ),
            (
                FineTuneConfig {
                    value_lr: -1e-4,
                    ..Default::default()
                },
                "fine_tune.value_lr",
            ),
            (
                FineTuneConfig {
                    value_lr: f64::NAN,
                    ..Default::default()
                },
                "fine_tune.value_lr",
            ),
            (
                FineTuneConfig {
                    policy_lr: f64::INFINITY,
                    ..Default::default()
                },
                "fine_tune.policy_lr",
            ),
        ];
        for (ft, needle) in cases {
            let e = ft.validate().unwrap_err();
            assert!(e.to_string().contains(needle), "{ft:?}: {e}");
        }
    }
}
