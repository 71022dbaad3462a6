//! The inner loop: `(meta-parameters, batch) -> adapted parameters`, a pure function shared by
//! meta-training, evaluation, fine-tuning and the browser. Per task: `k` SGD steps of the value
//! function on the Monte-Carlo loss, then `k` steps of the policy on AWR + advantage
//! regression, with advantages from the adapted value function. The gradients are written out
//! (see [`crate::nets`]), so on a plain backend adaptation needs no autodiff, and on an
//! autodiff backend the outer loop differentiates through it exactly.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::batch::TaskBatch;
use crate::config::MacawConfig;
use crate::layout::ModelLayout;
use crate::losses;
use crate::nets::{self, head_input, head_source_layer, policy_mean, MlpState, PolicyState};
use crate::params::Params;

/// Inner losses of each step (before the step), per task: `[T]`, without gradient.
#[derive(Clone, Debug)]
pub struct InnerLosses<B: Backend> {
    /// Value MC loss before each value step.
    pub value: Vec<Tensor<B, 1>>,
    /// Policy loss (AWR + advantage regression) before each policy step.
    pub policy: Vec<Tensor<B, 1>>,
}

/// The adapted networks of every task of a batch.
#[derive(Clone, Debug)]
pub struct Adapted<B: Backend> {
    /// Adapted value function.
    pub value: MlpState<B>,
    /// Adapted policy.
    pub policy: PolicyState<B>,
    /// Losses along the way.
    pub losses: InnerLosses<B>,
}

/// A = R + terminal_discount * V(terminal_obs) - V(obs) with the given value thetas; no gradient.
pub fn advantages<B: Backend>(
    layout: &ModelLayout,
    value: &[Tensor<B, 2>],
    batch: &TaskBatch<B>,
) -> Tensor<B, 3> {
    let value: Vec<_> = value.iter().map(|t| t.clone().detach()).collect();
    let n = batch.obs.dims()[1];
    let both = Tensor::cat(
        vec![
            batch.obs.clone().detach(),
            batch.terminal_obs.clone().detach(),
        ],
        1,
    );
    let v = nets::value(layout, &value, both);
    let (v_s, v_term) = (v.clone().narrow(1, 0, n), v.narrow(1, n, n));
    (batch.mc_return.clone() + batch.terminal_discount.clone() * v_term - v_s).detach()
}

/// `steps` SGD steps of the value function on the MC loss of `batch`.
pub fn adapt_value<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    start: &MlpState<B>,
    batch: &TaskBatch<B>,
    first_order: bool,
) -> (MlpState<B>, Vec<Tensor<B, 1>>) {
    let mut state = start.clone();
    let mut losses = Vec::new();
    for _ in 0..config.inner.steps {
        // First order: the inner gradient is a constant, so compute it outside the graph.
        let thetas = if first_order {
            state.detach()
        } else {
            state.thetas()
        };
        let trace = nets::forward(&layout.value, &thetas, batch.obs.clone());
        let v = trace.output();
        losses.push(losses::mse(v.clone(), batch.mc_return.clone()).detach());
        let d_v = losses::mse_grad(v, batch.mc_return.clone());
        let (grads, _) = nets::backward(&layout.value, &thetas, &trace, d_v, None);
        state = state.step(&layout.value, params, grads, first_order);
    }
    (state, losses)
}

/// Inner policy loss per task and its gradients: dL/dtheta of the body and of the head.
/// With `first_order` they are computed outside the autodiff graph.
#[allow(clippy::type_complexity)]
pub fn policy_inner_grads<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    state: &PolicyState<B>,
    adv: Tensor<B, 3>,
    batch: &TaskBatch<B>,
    first_order: bool,
) -> (Tensor<B, 1>, Vec<Tensor<B, 2>>, Option<Vec<Tensor<B, 2>>>) {
    let cfg = &config.loss;
    let thetas = |s: &MlpState<B>| if first_order { s.detach() } else { s.thetas() };
    let body = thetas(&state.body);
    let (mean, trace) = policy_mean(layout, &body, batch.obs.clone());
    let weights = losses::awr_weights(adv.clone(), cfg);
    let mut loss = losses::awr(mean.clone(), batch.actions.clone(), weights.clone(), cfg);
    let d_mean = losses::awr_grad(mean.clone(), batch.actions.clone(), weights, cfg);
    let d_pre = d_mean * (mean.powi_scalar(2).neg().add_scalar(1.0));
    let (mut extra, mut head_grads) = (None, None);
    if let (Some(head_spec), Some(head_state), Some(coef_idx)) =
        (&layout.head, &state.head, layout.adv_coef)
    {
        let head = thetas(head_state);
        let input_pre = head_input(layout, &trace, batch.actions.clone());
        let head_trace = nets::forward(
            head_spec,
            &head,
            burn::tensor::activation::relu(input_pre.clone()),
        );
        let out = head_trace.output();
        let mut coef = losses::adv_coef(params.tensors[coef_idx].clone());
        if first_order {
            coef = coef.detach();
        }
        loss = loss + losses::adv_regression(out.clone(), adv.clone(), coef.clone());
        let d_out = losses::adv_regression_grad(out, adv, coef);
        let (grads, d_input) = nets::backward(head_spec, &head, &head_trace, d_out, None);
        let d_input_pre = nets::relu_backward(d_input, &input_pre);
        let src = head_source_layer(layout);
        extra = Some((
            src,
            d_input_pre.narrow(2, 0, layout.policy.layers[src].d_out),
        ));
        head_grads = Some(grads);
    }
    let (body_grads, _) = nets::backward(&layout.policy, &body, &trace, d_pre, extra);
    (loss, body_grads, head_grads)
}

/// `steps` SGD steps of the policy on AWR + advantage regression with fixed advantages.
/// The last step of the advantage head is taken only with `adapt_head` (nothing after the
/// inner loop reads the head; without it the returned state has no head).
#[allow(clippy::too_many_arguments)]
pub fn adapt_policy<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    start: &PolicyState<B>,
    adv: Tensor<B, 3>,
    batch: &TaskBatch<B>,
    first_order: bool,
    adapt_head: bool,
) -> (PolicyState<B>, Vec<Tensor<B, 1>>) {
    let mut state = start.clone();
    let mut losses = Vec::new();
    for k in 0..config.inner.steps {
        let last = k + 1 == config.inner.steps;
        let (loss, body_grads, head_grads) = policy_inner_grads(
            layout,
            config,
            params,
            &state,
            adv.clone(),
            batch,
            first_order,
        );
        losses.push(loss.detach());
        let body = state
            .body
            .step(&layout.policy, params, body_grads, first_order);
        let head = match (&state.head, &layout.head, head_grads) {
            (Some(h), Some(spec), Some(g)) if !last || adapt_head => {
                Some(h.step(spec, params, g, first_order))
            }
            _ => None,
        };
        state = PolicyState { body, head };
    }
    (state, losses)
}

/// The meta-parameters' layer states (theta = W^wt z + b^wt of every layer), the start of
/// every adaptation. Computing them is a pass over every W^wt; a program that adapts the
/// same model many times computes them once.
#[derive(Clone, Debug)]
pub struct InitialStates<B: Backend> {
    /// Value function.
    pub value: MlpState<B>,
    /// Policy.
    pub policy: PolicyState<B>,
}

impl<B: Backend> InitialStates<B> {
    /// The states of these meta-parameters.
    pub fn new(layout: &ModelLayout, params: &Params<B>) -> Self {
        Self {
            value: MlpState::initial(&layout.value, params),
            policy: PolicyState::initial(layout, params),
        }
    }
}

/// What an adaptation computes beyond the adapted value function and policy body.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AdaptOptions {
    /// The inner gradients as constants of the autodiff graph: the first-order meta-gradient,
    /// and a smaller graph where nothing differentiates through the inner gradients.
    pub first_order: bool,
    /// Also take the advantage head's last step (nothing after the inner loop reads it).
    pub adapt_head: bool,
}

/// The inner loop on the tensor engine: value function and policy adapted on one batch per
/// task, starting from the meta-parameters' layer states `initial`
/// ([`InitialStates::new`] of the same `params`; a program that adapts one model many times
/// computes them once). The host engine's twin is [`crate::host::HostModel::adapt`].
pub fn adapt<B: Backend>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &Params<B>,
    initial: &InitialStates<B>,
    batch: &TaskBatch<B>,
    options: AdaptOptions,
) -> Adapted<B> {
    let AdaptOptions {
        first_order,
        adapt_head,
    } = options;
    let (value, value_losses) =
        adapt_value(layout, config, params, &initial.value, batch, first_order);
    let adv = advantages(layout, &value.thetas(), batch);
    let (policy, policy_losses) = adapt_policy(
        layout,
        config,
        params,
        &initial.policy,
        adv,
        batch,
        first_order,
        adapt_head,
    );
    Adapted {
        value,
        policy,
        losses: InnerLosses {
            value: value_losses,
            policy: policy_losses,
        },
    }
}
