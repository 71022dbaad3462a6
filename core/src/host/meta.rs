//! The meta-objective of a task minibatch and its gradient on the host engine. The value half
//! (value adaptation and the outer value loss) and the policy half (policy adaptation and the
//! outer AWR loss) share no parameters and meet only in the advantages, which carry no
//! gradient; so each half runs on its own tape, the two as the sides of a join on the
//! thread pool ([`super::parallel`]): one core each, and the large kernels of either on both
//! cores when the other half is finished or waiting.

use super::adapt::Advantage;
use super::batch::HostTasks;
use super::graph::Graph;
use super::kernels::{self, Real};
use super::parallel::{join, on_pool, receive};
use super::tape::{Factors, Var};
use crate::config::MacawConfig;
use crate::layout::ModelLayout;
use std::sync::mpsc::SyncSender;

/// The gradient of one parameter tensor: its values, or (a W^wt) the factors it is the sum
/// of, which the optimiser turns into rows as it goes ([`crate::optim::Adam::update_with`]).
#[derive(Clone, Debug, PartialEq)]
pub enum TensorGrad<R> {
    /// Every value, in the tensor's layout.
    Dense(Vec<R>),
    /// `lhs^T rhs`, `[P, c]`.
    Factored(Factors<R>),
}

impl<R: Real> TensorGrad<R> {
    /// The values, written out.
    pub fn into_dense(self) -> Vec<R> {
        match self {
            TensorGrad::Dense(v) => v,
            TensorGrad::Factored(f) => f.dense(),
        }
    }

    /// Whether every value is finite.
    pub fn finite(&self) -> bool {
        match self {
            TensorGrad::Dense(v) => kernels::all_finite(v),
            TensorGrad::Factored(f) => f.finite(),
        }
    }
}

/// The meta-objective, its terms (means over tasks, and per task), and the gradient of every
/// parameter tensor (layout order): `G` is the values (`Vec<R>`) from [`meta_gradient`], a
/// [`TensorGrad`] from [`meta_gradient_factored`].
#[derive(Clone, Debug)]
pub struct FastMetaGradient<G> {
    /// `(sum_t value_outer + policy_outer) / T`.
    pub objective: f64,
    /// Inner value loss before the first step, per task.
    pub value_inner: Vec<f64>,
    /// Inner policy loss before the first step, per task.
    pub policy_inner: Vec<f64>,
    /// Outer value loss, per task.
    pub value_outer: Vec<f64>,
    /// Outer AWR loss, per task.
    pub policy_outer: Vec<f64>,
    /// Gradient of the objective with respect to every parameter tensor.
    pub grads: Vec<G>,
    /// Whether every gradient value is finite (checked by each half on its own thread).
    pub grads_finite: bool,
}

fn values<R: Real>(g: &Graph<'_, R>, v: Var) -> Vec<f64> {
    g.tape.value(v).iter().map(|x| x.to_f64()).collect()
}

/// W^wt z of the weight-transform layers computed beforehand (by the optimiser, see
/// [`crate::optim::Adam::update_with_products`]), per MLP (value, policy body, advantage head)
/// and layer; an empty vector where there is none.
pub type CachedWz<R> = [Vec<Vec<R>>; 3];

/// One half's gradients, by layout index (`None` where none arrived).
type HalfGrads<R> = Vec<Option<TensorGrad<R>>>;

/// The gradients a tape holds for its leaves, by layout index; W^wt gradients as factors when
/// `factored`.
fn collect<R: Real>(g: &Graph<'_, R>, objective: Var, factored: bool) -> HalfGrads<R> {
    let mut grads = if factored {
        g.tape.backward_factored(objective)
    } else {
        g.tape.backward(objective)
    };
    g.leaves()
        .iter()
        .map(|leaf| {
            leaf.and_then(|v| match grads.take_factors(v) {
                Some(f) => Some(TensorGrad::Factored(f)),
                None => grads.take(v).map(TensorGrad::Dense),
            })
        })
        .collect()
}

/// One half's part of the objective, `sum_t loss_t / T`, differentiated: the loss per task,
/// the gradients of the parameters the half read, and whether they are all finite.
fn half_gradient<R: Real>(
    g: &mut Graph<'_, R>,
    loss: Var,
    tasks: usize,
    factored: bool,
) -> (Vec<f64>, HalfGrads<R>, bool) {
    let total = g.tape.sum_all(loss);
    let objective = g.tape.scale(total, 1.0 / tasks as f64);
    let grads = collect(g, objective, factored);
    let finite = grads.iter().flatten().all(TensorGrad::finite);
    (values(g, loss), grads, finite)
}

/// The policy half: adapt on the inner batch with its advantages, AWR loss of the adapted
/// policy on the outer batch. `adv_inner` and `adv_outer` deliver the advantages of the two
/// batches when they are needed (the value half computes them on another thread). Returns
/// (policy_inner, policy_outer, gradients).
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn policy_half<R: Real>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<R>],
    inner: &HostTasks<R>,
    outer: &HostTasks<R>,
    adv_inner: impl FnOnce() -> Vec<R> + Send,
    adv_outer: impl FnOnce() -> Vec<R>,
    factored: bool,
    cached: Option<&CachedWz<R>>,
) -> (Vec<f64>, Vec<f64>, HalfGrads<R>, bool) {
    let mut g = Graph::new(layout, config, params, true);
    let (bi, bo) = (g.batch(inner), g.batch(outer));
    let body0 = g.initial_mlp(&layout.policy, cached.map(|c| c[1].as_slice()));
    let head0 = layout
        .head
        .as_ref()
        .map(|h| g.initial_mlp(h, cached.map(|c| c[2].as_slice())));
    let mut adv_inner = Advantage::Later([inner.tasks, inner.len, 1], Box::new(adv_inner));
    let (body1, _, losses) = g.adapt_policy(&body0, head0.as_ref(), &mut adv_inner, &bi, false);
    let adv_outer = g.tape.constant([outer.tasks, outer.len, 1], adv_outer());
    let weights = g.awr_weights(adv_outer);
    let thetas = g.thetas(&body1, false);
    let (mean, _) = g.policy_mean(&thetas, bo.obs);
    let loss = g.awr(mean, bo.actions, weights);
    let (outer_loss, grads, finite) = half_gradient(&mut g, loss, inner.tasks, factored);
    (values(&g, losses[0]), outer_loss, grads, finite)
}

/// The meta-objective of a task minibatch and its exact gradient (second order, or first order
/// by configuration), as [`crate::meta::meta_gradient`] computes it.
pub fn meta_gradient<R: Real>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<R>],
    inner: &HostTasks<R>,
    outer: &HostTasks<R>,
) -> FastMetaGradient<Vec<R>> {
    let r = meta_gradient_with(layout, config, params, inner, outer, false, None);
    FastMetaGradient {
        objective: r.objective,
        value_inner: r.value_inner,
        policy_inner: r.policy_inner,
        value_outer: r.value_outer,
        policy_outer: r.policy_outer,
        grads: r.grads.into_iter().map(TensorGrad::into_dense).collect(),
        grads_finite: r.grads_finite,
    }
}

/// [`meta_gradient`] with the W^wt gradients as their factors, for the optimiser: it never
/// writes them out (which saves two passes over every W^wt and the check of them). `cached`
/// holds W^wt z of the layers where it is known already (one pass over each fewer).
pub fn meta_gradient_factored<R: Real>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<R>],
    inner: &HostTasks<R>,
    outer: &HostTasks<R>,
    cached: Option<&CachedWz<R>>,
) -> FastMetaGradient<TensorGrad<R>> {
    meta_gradient_with(layout, config, params, inner, outer, true, cached)
}

fn meta_gradient_with<R: Real>(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<R>],
    inner: &HostTasks<R>,
    outer: &HostTasks<R>,
    factored: bool,
    cached: Option<&CachedWz<R>>,
) -> FastMetaGradient<TensorGrad<R>> {
    let tasks = inner.tasks;
    // The value half sends the advantages of the inner batch as soon as the adapted value
    // function exists, and those of the outer batch after its outer forward pass.
    let (send_inner, recv_inner) = std::sync::mpsc::sync_channel::<Vec<R>>(1);
    let (send_outer, recv_outer) = std::sync::mpsc::sync_channel::<Vec<R>>(1);
    // While it waits, the policy half's core takes parts of the value half's work.
    let receive_inner = move || receive(&recv_inner).expect("the value half sends advantages");
    let receive_outer = move || receive(&recv_outer).expect("the value half sends advantages");
    let run_value = |send_inner: SyncSender<Vec<R>>, send_outer: SyncSender<Vec<R>>| {
        let mut g = Graph::new(layout, config, params, true);
        let (bi, bo) = (g.batch(inner), g.batch(outer));
        let v0 = g.initial_mlp(&layout.value, cached.map(|c| c[0].as_slice()));
        let (v1, value_losses) = g.adapt_value(&v0, &bi);
        let v1_thetas = g.thetas(&v1, false);
        // Advantages (no gradient): inner from the adapted V, outer bootstrapped from it. A
        // closed channel means the policy half ended early (it reports why).
        let adv_inner = g.advantages(&v1_thetas, &bi);
        let _ = send_inner.send(g.tape.value(adv_inner).to_vec());
        let v_outer = g.value(&v1_thetas, bo.obs);
        let v1_det = g.thetas(&v1, true);
        let r = g.bootstrapped_return(&v1_det, &bo);
        let v_outer_det = g.tape.detach(v_outer);
        let adv_outer = g.tape.sub(r, v_outer_det);
        let _ = send_outer.send(g.tape.value(adv_outer).to_vec());
        let target = g.mix_mlp(&v0, &v1, config.loss.target_tau, &layout.value);
        let target_thetas = g.thetas(&target, true);
        let y = g.bootstrapped_return(&target_thetas, &bo);
        let y = g.tape.detach(y);
        let loss = g.mse(v_outer, y);
        let (outer_loss, grads, finite) = half_gradient(&mut g, loss, tasks, factored);
        (values(&g, value_losses[0]), outer_loss, grads, finite)
    };
    let run_policy = || {
        policy_half(
            layout,
            config,
            params,
            inner,
            outer,
            receive_inner,
            receive_outer,
            factored,
            cached,
        )
    };
    // The value half runs first where there is one thread (the channels hold the advantages
    // for the policy half); with two cores the policy half starts at once on the other.
    let (
        (value_inner, value_outer, value_grads, value_finite),
        (policy_inner, policy_outer, policy_grads, policy_finite),
    ) = on_pool(|| join(move || run_value(send_inner, send_outer), run_policy));
    let grads_finite = value_finite && policy_finite;
    // The halves read disjoint parameters; a tensor neither reads (none in MACAW) gets zeros.
    let grads = value_grads
        .into_iter()
        .zip(policy_grads)
        .zip(params)
        .map(|((a, b), p)| match (a, b) {
            (Some(a), Some(b)) => {
                let mut a = a.into_dense();
                a.iter_mut().zip(b.into_dense()).for_each(|(x, y)| *x += y);
                TensorGrad::Dense(a)
            }
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => TensorGrad::Dense(vec![R::zero(); p.len()]),
        })
        .collect();
    let objective =
        (value_outer.iter().sum::<f64>() + policy_outer.iter().sum::<f64>()) / tasks as f64;
    FastMetaGradient {
        objective,
        value_inner,
        policy_inner,
        value_outer,
        policy_outer,
        grads,
        grads_finite,
    }
}
