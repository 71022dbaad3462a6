//! The multi-task baseline: one value function and one policy trained with the same losses on
//! the data of all training tasks at once, without meta-learning (no inner loop). At test time
//! it acts without knowing the task.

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
    optimizer: Adam,
}

impl<B: Backend> MultiTaskLearner<B> {
    /// A learner for these parameters.
    pub fn new(layout: ModelLayout, config: MacawConfig, params: Params<B>) -> Self {
        let sizes: Vec<usize> = layout.tensors.iter().map(|t| t.numel()).collect();
        let optimizer = Adam::new(
            &sizes,
            learning_rates(&layout, &config),
            config.outer.adam.clone(),
        );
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
        let total = (value_loss.sum() + policy_loss.sum()).div_scalar(batch.tasks() as f64);
        let grads = leaves.grads(&total.backward());
        self.optimizer.update(&mut self.host, &grads.into_host());
        self.params = Params::from_host(&self.layout, &self.host, &batch.obs.device());
        crate::params::scalar(total)
    }
}
