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
use crate::error::MacawError;
use crate::layout::{Group, ModelLayout, Net};
use crate::losses;
use crate::nets::{self, MlpState, PolicyState};
use crate::optim::Adam;
use crate::params::{scalar, Params};

/// The terms of the meta-objective, each per task (`[T]`).
#[derive(Clone, Debug)]
pub struct MetaTerms<B: Backend> {
    /// Inner value loss before the first step.
    pub value_inner: Tensor<B, 1>,
    /// Inner policy loss before the first step.
    pub policy_inner: Tensor<B, 1>,
    /// Outer value loss of the adapted value function.
    pub value_outer: Tensor<B, 1>,
    /// Outer policy loss (AWR and any further term) of the adapted policy.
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
pub(crate) fn meta_objective<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
) -> (Tensor<B, 1>, MetaTerms<B>) {
    let (total, terms, _) = meta_objective_with(layout, config, params, inner, outer, None);
    (total, terms)
}

/// The value half of the objective up to the point where the policy half can start: the
/// adapted value function, its outer predictions and the advantages (no gradient).
struct ValueAdaptation<B: Backend> {
    v0: MlpState<B>,
    v1: MlpState<B>,
    value_inner: Tensor<B, 1>,
    v_outer: Tensor<B, 3>,
    adv_inner: Tensor<B, 3>,
    adv_outer: Tensor<B, 3>,
}

fn value_adaptation<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
    fixed: Option<&StopGradients<B>>,
) -> ValueAdaptation<B> {
    let first_order = config.outer.meta_gradient == MetaGradient::FirstOrder;
    let v0 = MlpState::initial(&layout.value, params);
    let (v1, value_inner) = adapt_value(layout, config, params, &v0, inner, first_order);
    let v_outer = nets::value(layout, &v1.thetas(), outer.obs.clone());
    let (adv_inner, adv_outer) = match fixed {
        Some(f) => (f.adv_inner.clone(), f.adv_outer.clone()),
        None => {
            let v1_term = nets::value(layout, &v1.detach(), outer.terminal_obs.clone());
            let adv_outer = outer.mc_return.clone() + outer.terminal_discount.clone() * v1_term
                - v_outer.clone().detach();
            (advantages(layout, &v1.thetas(), inner), adv_outer.detach())
        }
    };
    ValueAdaptation {
        v0,
        v1,
        value_inner: value_inner[0].clone(),
        v_outer,
        adv_inner,
        adv_outer,
    }
}

/// Outer value loss per task ([`losses::value_outer_loss`]) against the bootstrapped target
/// of the soft-updated target network; returns it with the target.
fn value_outer<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    va: &ValueAdaptation<B>,
    outer: &TaskBatch<B>,
    fixed: Option<&StopGradients<B>>,
) -> (Tensor<B, 1>, Tensor<B, 3>) {
    let y = match fixed {
        Some(f) => f.value_target.clone(),
        None => {
            let target = va.v0.mix(&va.v1, config.loss.target_tau, &layout.value);
            let v_term = nets::value(layout, &target.detach(), outer.terminal_obs.clone());
            (outer.mc_return.clone() + outer.terminal_discount.clone() * v_term).detach()
        }
    };
    let loss = losses::value_outer_loss(va.v_outer.clone(), y.clone(), &config.loss);
    (loss, y)
}

/// The policy half: adaptation with the given advantages, then the outer policy loss of the
/// adapted policy ([`losses::policy_outer_loss`]). Returns (outer loss, inner loss before the
/// first step), each `[T]`.
fn policy_half<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
    adv_inner: Tensor<B, 3>,
    adv_outer: Tensor<B, 3>,
) -> (Tensor<B, 1>, Tensor<B, 1>) {
    let first_order = config.outer.meta_gradient == MetaGradient::FirstOrder;
    let p0 = PolicyState::initial(layout, params);
    let (p1, policy_inner) = adapt_policy(
        layout,
        config,
        params,
        &p0,
        adv_inner,
        inner,
        first_order,
        false,
    );
    let loss = losses::policy_outer_loss(layout, &p1.body, outer, adv_outer, &config.loss);
    (loss, policy_inner[0].clone())
}

/// `meta_objective` that also returns its stop-gradient quantities, or uses given ones.
pub fn meta_objective_with<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
    fixed: Option<&StopGradients<B>>,
) -> (Tensor<B, 1>, MetaTerms<B>, StopGradients<B>) {
    let tasks = inner.tasks() as f64;
    let va = value_adaptation(layout, config, params, inner, outer, fixed);
    let (value_outer, value_target) = value_outer(layout, config, &va, outer, fixed);
    let (policy_outer, policy_inner) = policy_half(
        layout,
        config,
        params,
        inner,
        outer,
        va.adv_inner.clone(),
        va.adv_outer.clone(),
    );
    let total = (value_outer.clone().sum() + policy_outer.clone().sum()).div_scalar(tasks);
    let terms = MetaTerms {
        value_inner: va.value_inner,
        policy_inner,
        value_outer: value_outer.detach(),
        policy_outer: policy_outer.detach(),
    };
    (
        total,
        terms,
        StopGradients {
            value_target,
            adv_inner: va.adv_inner,
            adv_outer: va.adv_outer,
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
    /// Outer policy loss (AWR and any further term) after adaptation.
    pub policy_outer: f64,
}

fn mean_of<B: Backend>(t: Tensor<B, 1>) -> f64 {
    scalar(t.mean())
}

impl<B: Backend> MetaTerms<B> {
    /// The mean over tasks of each term: inner value, inner policy, outer value, outer policy.
    fn means(&self) -> [f64; 4] {
        [
            &self.value_inner,
            &self.policy_inner,
            &self.value_outer,
            &self.policy_outer,
        ]
        .map(|t| mean_of(t.clone()))
    }
}

fn lift<B: Backend>(batch: &TaskBatch<B>) -> TaskBatch<Autodiff<B>> {
    batch.map(Tensor::<Autodiff<B>, 3>::from_inner)
}

/// Meta-parameters with their gradient at a task minibatch: `(objective, terms, gradients)`.
///
/// One graph on one thread: the value and policy halves are independent graphs in
/// principle, but burn 0.21's autodiff takes a process-wide lock for every operation and
/// during each backward pass, so two threads measured no faster than one (flex already runs
/// the large matmuls on both cores).
pub fn meta_gradient<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
) -> (f64, MetaTerms<B>, Params<B>) {
    let leaves = Params::<Autodiff<B>>::leaves(params);
    let (total, terms) = meta_objective(layout, config, &leaves, &lift(inner), &lift(outer));
    let grads = leaves.grads(&total.backward());
    let terms = MetaTerms {
        value_inner: terms.value_inner.inner(),
        policy_inner: terms.policy_inner.inner(),
        value_outer: terms.value_outer.inner(),
        policy_outer: terms.policy_outer.inner(),
    };
    (scalar(total), terms, grads)
}

/// One peer's share of a data-parallel meta-step: the tensor engine's meta-gradient of some of
/// the minibatch's tasks, each part weighted by `tasks here / tasks in the minibatch`, so that
/// the shares of all peers sum to the objective, terms and gradient of the whole minibatch.
#[derive(Clone, Debug)]
pub struct GradientShare<B: Backend> {
    /// This share's part of the objective.
    pub objective: f64,
    /// This share's part of the mean of each term: inner value, inner policy, outer value,
    /// outer policy loss.
    pub terms: [f64; 4],
    /// The weighted gradients, layout order.
    pub grads: Params<B>,
}

/// The [`GradientShare`] of the tasks of `inner`/`outer` in a minibatch of `total_tasks`.
pub fn gradient_share<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    inner: &TaskBatch<B>,
    outer: &TaskBatch<B>,
    total_tasks: usize,
) -> Result<GradientShare<B>, MacawError> {
    let here = inner.tasks();
    if here == 0 || here > total_tasks || outer.tasks() != here {
        return Err(MacawError::Data(format!(
            "a gradient share needs 1 to {total_tasks} tasks with as many outer as inner \
             batches, got {here} inner and {} outer",
            outer.tasks()
        )));
    }
    let w = here as f64 / total_tasks as f64;
    let (total, terms, grads) = meta_gradient(layout, config, params, inner, outer);
    Ok(GradientShare {
        objective: total * w,
        terms: terms.means().map(|t| t * w),
        grads: Params {
            tensors: grads.tensors.into_iter().map(|g| g.mul_scalar(w)).collect(),
        },
    })
}

/// Which implementation computes a meta-step: the host engine ([`crate::host`], the default) or
/// the tensor engine, the burn autodiff implementation of this module (any backend).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Engine {
    /// The host engine ([`crate::host`]): host arrays and a small tape, two threads natively.
    #[default]
    Host,
    /// The tensor engine: burn's autodiff on the learner's backend (any backend, the GPU
    /// included).
    Tensor,
}

/// Meta-training state: parameters and optimiser.
#[derive(Clone, Debug)]
pub struct MetaLearner<B: Backend> {
    /// Tensor layout.
    pub layout: ModelLayout,
    /// Configuration.
    pub config: MacawConfig,
    /// The meta-parameters in host memory (the optimiser's master copy), layout order.
    host: Vec<Vec<f32>>,
    /// Adam state.
    pub optimizer: Adam,
    /// Which implementation computes the meta-gradient.
    pub engine: Engine,
    device: B::Device,
    /// W^wt z of every weight-transform layer for the current parameters, where the last
    /// update computed it (empty vectors elsewhere).
    cached_wz: crate::host::CachedWz<f32>,
}

impl<B: Backend> MetaLearner<B> {
    /// A learner for fresh parameters (fast engine).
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
            host,
            optimizer,
            engine: Engine::default(),
            device,
            cached_wz: Default::default(),
        })
    }

    /// The same learner computing with another engine.
    pub fn with_engine(mut self, engine: Engine) -> Self {
        self.engine = engine;
        self
    }

    /// The current meta-parameters as tensors.
    pub fn params(&self) -> Params<B> {
        Params::from_host(&self.layout, &self.host, &self.device)
    }

    /// The current meta-parameters in host memory, layout order.
    pub fn host_params(&self) -> &[Vec<f32>] {
        &self.host
    }

    /// One meta-step on a task minibatch given as one host batch per task (inner and outer).
    pub fn step_host(
        &mut self,
        inner: &[crate::batch::HostBatch],
        outer: &[crate::batch::HostBatch],
    ) -> Result<MetaReport, MacawError> {
        match self.engine {
            Engine::Host => {
                let inner = crate::host::HostTasks::from_batches(inner)?;
                let outer = crate::host::HostTasks::from_batches(outer)?;
                self.step_fast(&inner, &outer)
            }
            Engine::Tensor => {
                let inner = TaskBatch::<B>::from_host(inner, &self.device)?;
                let outer = TaskBatch::<B>::from_host(outer, &self.device)?;
                self.step(&inner, &outer)
            }
        }
    }

    fn step_fast(
        &mut self,
        inner: &crate::host::HostTasks<f32>,
        outer: &crate::host::HostTasks<f32>,
    ) -> Result<MetaReport, MacawError> {
        // The W^wt gradients stay factors: Adam forms their rows as it goes.
        let (layout, config) = (&self.layout, &self.config);
        let cached = Some(&self.cached_wz);
        let r =
            crate::host::meta_gradient_factored(layout, config, &self.host, inner, outer, cached);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let terms = [
            mean(&r.value_inner),
            mean(&r.policy_inner),
            mean(&r.value_outer),
            mean(&r.policy_outer),
        ];
        // Adam also computes the next step's W^wt z as it updates each block of W^wt.
        let layers = weight_transform_layers(layout);
        let pairs: Vec<(usize, usize)> = layers.iter().map(|l| (l.2, l.3)).collect();
        let mut cached_wz = crate::host::CachedWz::default();
        let report = self.apply(r.objective, r.grads_finite, terms, |adam, host| {
            let products = adam.update_with_products(host, &r.grads, &pairs);
            for (&(mlp, layer, _, _), wz) in layers.iter().zip(products) {
                let per_layer = cached_wz.get_mut(mlp);
                per_layer.resize(per_layer.len().max(layer + 1), Vec::new());
                per_layer[layer] = wz.unwrap_or_default();
            }
        })?;
        self.cached_wz = cached_wz;
        Ok(report)
    }

    /// Checks the objective and the gradients, then updates the parameters with `update`.
    fn apply(
        &mut self,
        total: f64,
        grads_finite: bool,
        terms: [f64; 4],
        update: impl FnOnce(&mut Adam, &mut [Vec<f32>]),
    ) -> Result<MetaReport, MacawError> {
        if !total.is_finite() || !grads_finite {
            return Err(MacawError::NonFinite(format!(
                "meta-step {}: objective {total} or its gradient is not finite",
                self.optimizer.step + 1
            )));
        }
        update(&mut self.optimizer, &mut self.host);
        Ok(MetaReport {
            step: self.optimizer.step,
            value_inner: terms[0],
            policy_inner: terms[1],
            value_outer: terms[2],
            policy_outer: terms[3],
        })
    }

    /// One Adam step with a meta-gradient computed elsewhere (the sum of the peers'
    /// [`GradientShare`]s of a data-parallel step): `objective` and `terms` as the step's
    /// report, `grads` one host vector per tensor in layout order. Refused, leaving the
    /// parameters untouched, when a size differs from the layout or a value is not finite.
    pub fn apply_gradient(
        &mut self,
        objective: f64,
        terms: [f64; 4],
        grads: &[Vec<f32>],
    ) -> Result<MetaReport, MacawError> {
        let sizes = self.layout.tensors.iter().map(|t| t.numel());
        if grads.len() != self.layout.tensors.len()
            || grads.iter().zip(sizes).any(|(g, n)| g.len() != n)
        {
            return Err(MacawError::Data(format!(
                "a meta-gradient of {} tensors does not match the model's {} tensors or their sizes",
                grads.len(),
                self.layout.tensors.len()
            )));
        }
        let finite = grads.iter().all(|g| crate::host::kernels::all_finite(g));
        let report = self.apply(objective, finite, terms, |adam, host| {
            adam.update(host, grads)
        })?;
        self.cached_wz = Default::default();
        Ok(report)
    }

    /// One meta-step on a task minibatch (inner batches and outer batches, `[T, N, ...]`).
    /// Stops with an error, leaving the parameters untouched, when a loss or gradient is not finite.
    pub fn step(
        &mut self,
        inner: &TaskBatch<B>,
        outer: &TaskBatch<B>,
    ) -> Result<MetaReport, MacawError> {
        if self.engine == Engine::Host {
            let inner = crate::host::HostTasks::from_task_batch(inner);
            let outer = crate::host::HostTasks::from_task_batch(outer);
            return self.step_fast(&inner, &outer);
        }
        let params = self.params();
        let (total, terms, grads) =
            meta_gradient(&self.layout, &self.config, &params, inner, outer);
        self.apply_gradient(total, terms.means(), &grads.into_host())
    }
}

/// `(MLP, layer, W^wt index, z index)` of every weight-transform layer.
fn weight_transform_layers(layout: &ModelLayout) -> Vec<(Net, usize, usize, usize)> {
    let mut out = Vec::new();
    for net in Net::ALL {
        for (i, l) in layout
            .mlp(net)
            .iter()
            .flat_map(|s| s.layers.iter())
            .enumerate()
        {
            if let (crate::config::LayerKind::WeightTransform, Some(z)) = (l.kind, l.z) {
                out.push((net, i, l.w, z));
            }
        }
    }
    out
}

/// Learning rate of every tensor from its group (step sizes frozen when not learned).
pub(crate) fn learning_rates(layout: &ModelLayout, config: &MacawConfig) -> Vec<f64> {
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
