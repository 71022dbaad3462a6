//! The outer loop: the meta-objective of a task minibatch and one meta-training step.
//!
//! Per task (all tasks of the minibatch at once, batched along the first dimension):
//! copy V to a target; one value step on the MC loss; soft-update the target towards the
//! adapted V; outer value loss of the adapted V against the bootstrapped target; policy step
//! with advantages from the adapted V; outer AWR loss of the adapted policy. The outer losses
//! are averaged over tasks. On an autodiff backend the gradient of the objective is the exact
//! second-order meta-gradient (or the first-order one, by configuration).

use burn::backend::Autodiff;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::adapt::{adapt_policy, adapt_value, advantages};
use crate::batch::TaskBatch;
use crate::config::{MacawConfig, MetaGradient};
use crate::layout::{Group, ModelLayout};
use crate::losses;
use crate::nets::{self, policy_mean, MlpState, PolicyState};
use crate::optim::Adam;
use crate::params::{scalar, Params};
use crate::MacawError;

/// The terms of the meta-objective, each per task (`[T]`).
#[derive(Clone, Debug)]
pub struct MetaTerms<B: Backend> {
    /// Inner value loss before the first step.
    pub value_inner: Tensor<B, 1>,
    /// Inner policy loss before the first step.
    pub policy_inner: Tensor<B, 1>,
    /// Outer value loss of the adapted value function.
    pub value_outer: Tensor<B, 1>,
    /// Outer AWR loss of the adapted policy.
    pub policy_outer: Tensor<B, 1>,
}

/// The quantities of the objective that carry no gradient (targets and advantages). Fixing
/// them turns the objective into a function whose ordinary gradient is the meta-gradient,
/// which is what a finite-difference check needs.
#[derive(Clone, Debug)]
pub struct StopGradients<B: Backend> {
    /// Bootstrapped outer value target `[T, N, 1]`.
    pub value_target: Tensor<B, 3>,
    /// Advantages of the inner batch `[T, N, 1]`.
    pub adv_inner: Tensor<B, 3>,
    /// Advantages of the outer batch `[T, N, 1]`.
    pub adv_outer: Tensor<B, 3>,
}

/// Meta-objective of a task minibatch: `(sum_t value_outer + policy_outer) / T` as `[1]`,
/// and its terms.
pub fn meta_objective<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
) -> (Tensor<B, 1>, MetaTerms<B>) {
    let (total, terms, _) = meta_objective_with(layout, config, params, inner, outer, None);
    (total, terms)
}

/// [`meta_objective`] that also returns its stop-gradient quantities, or uses given ones.
pub fn meta_objective_with<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
    fixed: Option<&StopGradients<B>>,
) -> (Tensor<B, 1>, MetaTerms<B>, StopGradients<B>) {
    let first_order = config.outer.meta_gradient == MetaGradient::FirstOrder;
    let tasks = inner.tasks() as f64;
    let v0 = MlpState::initial(&layout.value, params);
    let (v1, value_inner) = adapt_value(layout, config, params, &v0, inner, first_order);
    let target = v0.mix(&v1, config.loss.target_tau, &layout.value, params);

    let v1_thetas = v1.thetas();
    let v_outer = nets::value(layout, &v1_thetas, outer.obs.clone());
    let v_target_term = nets::value(layout, &target.detach(), outer.terminal_obs.clone()).detach();
    let y = match fixed {
        Some(f) => f.value_target.clone(),
        None => {
            (outer.mc_return.clone() + outer.terminal_discount.clone() * v_target_term).detach()
        }
    };
    let value_outer = losses::mse(v_outer.clone(), y.clone());

    let adv_inner = match fixed {
        Some(f) => f.adv_inner.clone(),
        None => advantages(layout, &v1_thetas, inner),
    };
    let p0 = PolicyState::initial(layout, params);
    let (p1, policy_inner) = adapt_policy(
        layout,
        config,
        params,
        &p0,
        adv_inner.clone(),
        inner,
        first_order,
        false,
    );
    let v1_term = nets::value(layout, &v1.detach(), outer.terminal_obs.clone());
    let adv_outer = match fixed {
        Some(f) => f.adv_outer.clone(),
        None => (outer.mc_return.clone() + outer.terminal_discount.clone() * v1_term
            - v_outer.clone().detach())
        .detach(),
    };
    let weights = losses::awr_weights(adv_outer.clone(), &config.loss);
    let (mean, _) = policy_mean(layout, &p1.body.thetas(), outer.obs.clone());
    let policy_outer = losses::awr(mean, outer.actions.clone(), weights, &config.loss);

    let total = (value_outer.clone().sum() + policy_outer.clone().sum()).div_scalar(tasks);
    let terms = MetaTerms {
        value_inner: value_inner[0].clone(),
        policy_inner: policy_inner[0].clone(),
        value_outer: value_outer.detach(),
        policy_outer: policy_outer.detach(),
    };
    (
        total,
        terms,
        StopGradients {
            value_target: y,
            adv_inner,
            adv_outer,
        },
    )
}

/// Mean over tasks of each term of one meta-step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetaReport {
    /// Meta-step number (after this step).
    pub step: u64,
    /// Inner value loss before adaptation.
    pub value_inner: f64,
    /// Inner policy loss before adaptation.
    pub policy_inner: f64,
    /// Outer value loss after adaptation.
    pub value_outer: f64,
    /// Outer AWR loss after adaptation.
    pub policy_outer: f64,
}

fn mean_of<B: Backend>(t: Tensor<B, 1>) -> f64 {
    scalar(t.mean())
}

/// Meta-parameters with their gradient at a task minibatch: `(objective, terms, gradients)`.
pub fn meta_gradient<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
) -> (f64, MetaTerms<B>, Params<B>) {
    let leaves = Params::<Autodiff<B>>::leaves(params);
    let lift = |t: Tensor<B, 3>| Tensor::<Autodiff<B>, 3>::from_inner(t);
    let (inner_a, outer_a) = (inner.map(lift), outer.map(lift));
    let (total, terms) = meta_objective(layout, config, &leaves, &inner_a, &outer_a);
    let grads = total.backward();
    let g = leaves.grads(&grads);
    let terms = MetaTerms {
        value_inner: terms.value_inner.inner(),
        policy_inner: terms.policy_inner.inner(),
        value_outer: terms.value_outer.inner(),
        policy_outer: terms.policy_outer.inner(),
    };
    (scalar(total), terms, g)
}

/// Meta-training state: parameters and optimiser.
#[derive(Clone, Debug)]
pub struct MetaLearner<B: Backend> {
    /// Tensor layout.
    pub layout: ModelLayout,
    /// Configuration.
    pub config: MacawConfig,
    /// Current meta-parameters.
    pub params: Params<B>,
    /// The same values in host memory (the optimiser's master copy).
    host: Vec<Vec<f32>>,
    /// Adam state.
    pub optimizer: Adam,
    device: B::Device,
}

impl<B: Backend> MetaLearner<B> {
    /// A learner for fresh parameters.
    pub fn new(
        layout: ModelLayout,
        config: MacawConfig,
        params: Params<B>,
    ) -> Result<Self, MacawError> {
        config.validate()?;
        let lrs = learning_rates(&layout, &config);
        let sizes: Vec<usize> = layout.tensors.iter().map(|t| t.numel()).collect();
        let optimizer = Adam::new(&sizes, lrs, config.outer.adam.clone());
        let host = params.to_host();
        let device = params.tensors[0].device();
        Ok(Self {
            layout,
            config,
            params,
            host,
            optimizer,
            device,
        })
    }

    /// One meta-step on a task minibatch (inner batches and outer batches, `[T, N, ...]`).
    /// Stops with an error, leaving the parameters untouched, when a loss or gradient is not finite.
    pub fn step(
        &mut self,
        inner: &TaskBatch<B>,
        outer: &TaskBatch<B>,
    ) -> Result<MetaReport, MacawError> {
        let (total, terms, grads) =
            meta_gradient(&self.layout, &self.config, &self.params, inner, outer);
        let grads = grads.into_host();
        if !total.is_finite() || grads.iter().any(|g| g.iter().any(|v| !v.is_finite())) {
            return Err(MacawError::NonFinite(format!(
                "meta-step {}: objective {total} or its gradient is not finite",
                self.optimizer.step + 1
            )));
        }
        self.optimizer.update(&mut self.host, &grads);
        self.params = Params::from_host(&self.layout, &self.host, &self.device);
        Ok(MetaReport {
            step: self.optimizer.step,
            value_inner: mean_of(terms.value_inner),
            policy_inner: mean_of(terms.policy_inner),
            value_outer: mean_of(terms.value_outer),
            policy_outer: mean_of(terms.policy_outer),
        })
    }
}

/// Learning rate of every tensor from its group (step sizes frozen when not learned).
pub fn learning_rates(layout: &ModelLayout, config: &MacawConfig) -> Vec<f64> {
    layout
        .tensors
        .iter()
        .map(|t| match t.group {
            Group::Value => config.outer.value_lr,
            Group::Policy => config.outer.policy_lr,
            Group::Adaptation if t.name.ends_with(".step") && !config.inner.learn_step_sizes => 0.0,
            Group::Adaptation => config.outer.adaptation_lr,
        })
        .collect()
}
