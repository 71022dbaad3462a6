//! The meta-objective of a task minibatch and its gradient on the host engine, as
//! [`crate::meta`] computes it (its twin). The value half (value adaptation and the outer
//! value loss) and the policy half (policy adaptation and the outer AWR loss) share no
//! parameters and meet only in the advantages, which carry no gradient; so each half runs on
//! its own tape, and the gradient of the objective is the two halves' gradients side by side.
//! Below, top to bottom: the entry points, the value half, the policy half, how they combine.
//! How the halves are scheduled (the two sides of a join on the thread pool, one core each,
//! and the large kernels of either on both cores when the other half is finished or waiting)
//! is [`super::parallel::halves`]'s business.

use super::adapt::Advantage;
use super::batch::{BatchVars, HostTasks};
use super::graph::Graph;
use super::kernels::{self, Real};
use super::parallel::{self, Give, Take};
use super::tape::{Factors, Var};
use crate::config::MacawConfig;
use crate::layout::{ModelLayout, Net};

/// The gradient of one parameter tensor: its values, or (a W^wt) the factors it is the sum
/// of, which the optimiser turns into rows as it goes (`Adam::update_with_products`).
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
    /// Outer policy loss (AWR and any further term), per task.
    pub policy_outer: Vec<f64>,
    /// Gradient of the objective with respect to every parameter tensor.
    pub grads: Vec<G>,
    /// Whether every gradient value is finite (checked by each half on its own thread).
    pub grads_finite: bool,
}

/// W^wt z of the weight-transform layers computed beforehand (by the optimiser, see
/// `Adam::update_with_products`), per MLP and layer; an empty vector where there is none.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CachedWz<R> {
    /// The value function's layers.
    pub value: Vec<Vec<R>>,
    /// The policy body's layers.
    pub policy: Vec<Vec<R>>,
    /// The advantage head's layers.
    pub head: Vec<Vec<R>>,
}

impl<R> CachedWz<R> {
    /// The layers of MLP `net`.
    pub(crate) fn get(&self, net: Net) -> &[Vec<R>] {
        match net {
            Net::Value => &self.value,
            Net::Policy => &self.policy,
            Net::Head => &self.head,
        }
    }

    /// The layers of MLP `net`, to fill in.
    pub(crate) fn get_mut(&mut self, net: Net) -> &mut Vec<Vec<R>> {
        match net {
            Net::Value => &mut self.value,
            Net::Policy => &mut self.policy,
            Net::Head => &mut self.head,
        }
    }
}

/// One half's gradients, by layout index (`None` where none arrived).
type HalfGrads<R> = Vec<Option<TensorGrad<R>>>;

/// What one half gives the meta-gradient: its inner loss before the first step and its outer
/// loss (per task), the gradients of the parameters it read, and whether they are all finite.
struct Half<R> {
    inner_loss: Vec<f64>,
    outer_loss: Vec<f64>,
    grads: HalfGrads<R>,
    finite: bool,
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
    let r = meta_gradient_with(MetaInputs {
        layout,
        config,
        params,
        inner,
        outer,
        factored: false,
        cached: None,
    });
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
    meta_gradient_with(MetaInputs {
        layout,
        config,
        params,
        inner,
        outer,
        factored: true,
        cached,
    })
}

/// What both halves of a meta-gradient read: the model, its parameters, the task batches,
/// whether the W^wt gradients stay factored, and the W^wt z already known.
#[derive(Clone, Copy)]
struct MetaInputs<'a, R: Real> {
    layout: &'a ModelLayout,
    config: &'a MacawConfig,
    params: &'a [Vec<R>],
    inner: &'a HostTasks<R>,
    outer: &'a HostTasks<R>,
    factored: bool,
    cached: Option<&'a CachedWz<R>>,
}

impl<'a, R: Real> MetaInputs<'a, R> {
    /// A differentiable graph over the parameters, with the inner and outer batches on it.
    fn graph(self) -> (Graph<'a, R>, BatchVars, BatchVars) {
        let mut g = Graph::new(self.layout, self.config, self.params, true);
        let (bi, bo) = (g.batch(self.inner), g.batch(self.outer));
        (g, bi, bo)
    }
}

/// The two halves on the two cores ([`parallel::halves`]: the scheduling, apart from the
/// mathematics below), then combined.
fn meta_gradient_with<R: Real>(x: MetaInputs<'_, R>) -> FastMetaGradient<TensorGrad<R>> {
    // The value half hands the policy half the advantages of the inner batch, then those of
    // the outer batch.
    let (value, policy) = parallel::halves(
        |[adv_inner, adv_outer]: [Give<Vec<R>>; 2]| {
            value_half(x, |a| adv_inner.give(a), |a| adv_outer.give(a))
        },
        |[adv_inner, adv_outer]: [Take<Vec<R>>; 2]| {
            policy_half(x, move || adv_inner.take(), move || adv_outer.take())
        },
    );
    combine(value, policy, x.params, x.inner.tasks)
}

/// The value half: adapt the value function on the inner batch, then the outer value loss of
/// the adapted function against the bootstrapped return of the target network (the
/// meta-parameters soft-updated towards the adapted ones). On the way it gives the policy half
/// the advantages (no gradient) of the inner batch (`adv_inner`) as soon as the adapted value
/// function exists, and those of the outer batch (`adv_outer`), bootstrapped from it, after
/// its outer forward pass.
fn value_half<R: Real>(
    x: MetaInputs<'_, R>,
    adv_inner: impl FnOnce(Vec<R>),
    adv_outer: impl FnOnce(Vec<R>),
) -> Half<R> {
    let (layout, cached) = (x.layout, x.cached);
    let (mut g, bi, bo) = x.graph();
    let v0 = g.initial_mlp(&layout.value, cached.map(|c| c.get(Net::Value)));
    let (v1, value_losses) = g.adapt_value(&v0, &bi);
    let v1_thetas = g.thetas(&v1, false);
    // Advantages: inner from the adapted V, outer bootstrapped from it.
    let a_inner = g.advantages(&v1_thetas, &bi);
    adv_inner(g.tape.value(a_inner).to_vec());
    let v_outer = g.value(&v1_thetas, bo.obs);
    let v1_det = g.thetas(&v1, true);
    let r = g.bootstrapped_return(&v1_det, &bo);
    let v_outer_det = g.tape.detach(v_outer);
    let a_outer = g.tape.sub(r, v_outer_det);
    adv_outer(g.tape.value(a_outer).to_vec());
    // The outer value loss against the target network's bootstrapped return.
    let target = g.mix_mlp(&v0, &v1, x.config.loss.target_tau, &layout.value);
    let target_thetas = g.thetas(&target, true);
    let y = g.bootstrapped_return(&target_thetas, &bo);
    let y = g.tape.detach(y);
    let loss = g.value_outer_loss(v_outer, y);
    let (outer_loss, grads, finite) = half_gradient(&mut g, loss, x.inner.tasks, x.factored);
    Half {
        inner_loss: values(&g, value_losses[0]),
        outer_loss,
        grads,
        finite,
    }
}

/// The policy half: adapt on the inner batch with its advantages, then the outer policy loss
/// (`Graph::policy_outer_loss`) of the adapted policy on the outer batch. `adv_inner` and
/// `adv_outer` deliver the advantages of the two batches when they are needed (the value half
/// computes them on another thread).
fn policy_half<R: Real>(
    x: MetaInputs<'_, R>,
    adv_inner: impl FnOnce() -> Vec<R> + Send,
    adv_outer: impl FnOnce() -> Vec<R>,
) -> Half<R> {
    let (layout, cached) = (x.layout, x.cached);
    let (mut g, bi, bo) = x.graph();
    let body0 = g.initial_mlp(&layout.policy, cached.map(|c| c.get(Net::Policy)));
    let head0 = layout
        .head
        .as_ref()
        .map(|h| g.initial_mlp(h, cached.map(|c| c.get(Net::Head))));
    let mut adv_inner = Advantage::Later([x.inner.tasks, x.inner.len, 1], Box::new(adv_inner));
    let (body1, _, losses) = g.adapt_policy(&body0, head0.as_ref(), &mut adv_inner, &bi, false);
    let adv_outer = g
        .tape
        .constant([x.outer.tasks, x.outer.len, 1], adv_outer());
    let loss = g.policy_outer_loss(&body1, &bo, adv_outer);
    let (outer_loss, grads, finite) = half_gradient(&mut g, loss, x.inner.tasks, x.factored);
    Half {
        inner_loss: values(&g, losses[0]),
        outer_loss,
        grads,
        finite,
    }
}

/// The meta-gradient of the two halves: the objective `(sum_t value_outer + policy_outer) /
/// T`, and each parameter's gradient from the half that read it (the halves read disjoint
/// parameters; a tensor neither reads, none in MACAW, gets zeros).
fn combine<R: Real>(
    value: Half<R>,
    policy: Half<R>,
    params: &[Vec<R>],
    tasks: usize,
) -> FastMetaGradient<TensorGrad<R>> {
    let grads = value
        .grads
        .into_iter()
        .zip(policy.grads)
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
    let objective = (value.outer_loss.iter().sum::<f64>() + policy.outer_loss.iter().sum::<f64>())
        / tasks as f64;
    FastMetaGradient {
        objective,
        value_inner: value.inner_loss,
        policy_inner: policy.inner_loss,
        value_outer: value.outer_loss,
        policy_outer: policy.outer_loss,
        grads,
        grads_finite: value.finite && policy.finite,
    }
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

fn values<R: Real>(g: &Graph<'_, R>, v: Var) -> Vec<f64> {
    g.tape.value(v).iter().map(|x| x.to_f64()).collect()
}
