//! The inner loop on the host engine, as [`crate::adapt`] computes it (its twin): the
//! advantages, `k` value steps on the Monte-Carlo loss, then `k` policy steps on AWR and the
//! advantage head's regression, with the inner policy gradient in one function of three forms
//! (`PolicyGradForm`: on a tape with gradients for the meta-gradient; for adaptation, with
//! the weight gradients deferred, the advantages read before or after most of the backward
//! pass). Then adaptation itself: a model's parameters in host memory with W^wt z of
//! every layer computed once, so an adaptation is the forward and backward passes on the
//! batch plus two passes over each W^wt (as [`crate::adapt::adapt`] computes it), made
//! block by block from a copy of W^wt by columns where that is faster (so that W^wt is read
//! from memory once, see [`super::column_blocks`]).

use super::batch::{BatchVars, HostTasks};
use super::column_blocks::{self, ColumnBlocks};
use super::direct;
use super::graph::Graph;
use super::kernels::Real;
use super::layers::{GradJob, LayerGrads, Mlp};
use super::nets::{head_source_layer, Trace};
use super::parallel::{halves, Give, Take};
use super::tape::Var;
use crate::batch::HostBatch;
use crate::config::{LayerKind, MacawConfig};
use crate::error::MacawError;
use crate::layout::{MlpSpec, ModelLayout, Net};

/// One deferred weight-gradient job per layer: layer i's input with its pre-activation
/// gradient `dps[i]` scaled row by row by `factor`.
fn deferred_jobs(inputs: &[Var], dps: &[Option<Var>], factor: Var) -> Vec<GradJob> {
    dps.iter()
        .enumerate()
        .map(|(i, dp)| (inputs[i], vec![(dp.expect("every layer"), factor)]))
        .collect()
}

/// The advantages the policy steps weight by: a node, or values still being computed (by the
/// value half on another thread) with their shape.
pub enum Advantage<'c, R> {
    /// Already on the tape.
    Ready(Var),
    /// Computed when first needed.
    Later([usize; 3], Box<dyn FnOnce() -> Vec<R> + Send + 'c>),
}

/// How [`Graph::policy_inner_grads`] computes the inner policy gradient. The three forms give
/// the same gradient up to f32 rounding (the factors that depend on the advantages are
/// multiplied in at different points), and each one's rounding is pinned: the tape's by the
/// meta-gradient, the others by adaptation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PolicyGradForm {
    /// On a tape with gradients (meta-training): the gradient of the loss as tape nodes,
    /// weight gradients included, so that the meta-gradient flows through it.
    Tape,
    /// On a tape without gradients, with the advantages read first
    /// ([`Graph::with_advantages_first`], one thread): the AWR gradient scaled by the weights,
    /// the head's by `out - A`, then one backward pass through the head and the body.
    AfterAdvantages,
    /// On a tape without gradients, with most of the backward pass done before the
    /// advantages are read (two cores, while the value half computes them): pre-activation
    /// gradients for unit factors, scaled row by row when the advantages arrive.
    ByRows,
}

/// The advantage head's part of a policy step: its forward pass and coefficient.
struct HeadPass<'s> {
    spec: &'s MlpSpec,
    thetas: Vec<Var>,
    /// The head input's pre-activation (see [`Graph::head_input`]).
    input_pre: Var,
    trace: Trace,
    /// The head's output `[T, N, 1]`.
    out: Var,
    /// The regression's coefficient softplus(raw) (detached for the first order).
    coef: Var,
}

impl<'a, R: Real> Graph<'a, R> {
    /// A = R + terminal_discount V(terminal_obs) - V(obs), constant. No gradient flows
    /// through the advantages, so the two forward passes run outside the tape, as two parts
    /// that the other core takes when it is free (the policy half waits for them).
    pub fn advantages(&mut self, value: &[Var], batch: &BatchVars) -> Var {
        let spec = &self.layout.value;
        let [t, n, _] = self.tape.shape(batch.obs);
        let tape = &self.tape;
        let thetas: Vec<(&[R], usize)> = value
            .iter()
            .map(|&v| (tape.value(v), tape.shape(v)[0]))
            .collect();
        let v = |x: Var| direct::forward_values(spec, &thetas, tape.value(x), t, n);
        let (v_s, v_term) = super::parallel::join(|| v(batch.obs), || v(batch.terminal_obs));
        let (r, d) = (
            tape.value(batch.mc_return),
            tape.value(batch.terminal_discount),
        );
        let a = (0..t * n)
            .map(|i| (r[i] + d[i] * v_term[i]) - v_s[i])
            .collect();
        self.tape.constant([t, n, 1], a)
    }

    /// `steps` value steps on the MC loss; returns the adapted state and the losses.
    pub fn adapt_value(&mut self, start: &Mlp, batch: &BatchVars) -> (Mlp, Vec<Var>) {
        let spec = &self.layout.value;
        let first_order = self.first_order();
        let mut state = start.clone();
        let mut losses = Vec::new();
        for _ in 0..self.config.inner.steps {
            let thetas = self.thetas(&state, first_order);
            let trace = self.forward(spec, &thetas, batch.obs);
            let v = *trace.pre.last().expect("a layer");
            let loss = self.mse(v, batch.mc_return);
            losses.push(self.tape.detach(loss));
            let d_v = self.mse_grad(v, batch.mc_return);
            let (grads, _) = self.backward(spec, &thetas, &trace, d_v, None, false);
            state = self.step_mlp(spec, &state, &grads);
        }
        (state, losses)
    }

    /// Inner policy loss and its gradients (body, head; on a tape without gradients still to
    /// compute, see [`LayerGrads`]). The forward passes of body and head run before the
    /// advantages are read, so a pending advantage can still be on its way. The gradient is
    /// computed in one of three forms (`PolicyGradForm`): on the tape where gradients are
    /// recorded, otherwise with the weight gradients deferred, the advantages read before or
    /// after most of the backward pass ([`Graph::with_advantages_first`]).
    pub fn policy_inner_grads(
        &mut self,
        body: &Mlp,
        head: Option<&Mlp>,
        adv: &mut Advantage<'_, R>,
        batch: &BatchVars,
    ) -> (Var, LayerGrads, Option<LayerGrads>) {
        let form = match (self.grad, self.advantages_first) {
            (true, _) => PolicyGradForm::Tape,
            (false, true) => PolicyGradForm::AfterAdvantages,
            (false, false) => PolicyGradForm::ByRows,
        };
        let first_order = self.first_order();
        let layout = self.layout;
        let body_t = self.thetas(body, first_order);
        let (mean, trace) = self.policy_mean(&body_t, batch.obs);
        let head = match (&layout.head, head, layout.adv_coef) {
            (Some(spec), Some(head), Some(coef_idx)) => {
                let thetas = self.thetas(head, first_order);
                let (input_pre, input) = self.head_input(&trace, batch.actions);
                let trace = self.forward(spec, &thetas, input);
                let out = *trace.pre.last().expect("a layer");
                let mut coef = self.adv_coef(coef_idx);
                if first_order {
                    coef = self.tape.detach(coef);
                }
                Some(HeadPass {
                    spec,
                    thetas,
                    input_pre,
                    trace,
                    out,
                    coef,
                })
            }
            _ => None,
        };
        match form {
            // The gradient as tape nodes (its twins: the next arm and `policy_grads_by_rows`).
            PolicyGradForm::Tape => {
                let adv = self.resolve(adv);
                let (loss, weights) = self.policy_inner_loss(mean, batch, adv, head.as_ref());
                let d_mean = self.awr_grad(mean, batch.actions, weights);
                let dm = self.tape.one_minus_sq(mean);
                let top = self.tape.mul(d_mean, dm);
                let head = head.map(|h| {
                    let d_out = self.mse_grad(h.out, adv);
                    let d_out = self.tape.mul(d_out, h.coef);
                    (h, d_out)
                });
                let (body_grads, head_grads) =
                    self.one_backward_pass(&body_t, &trace, top, head, true);
                (loss, body_grads, head_grads)
            }
            // Scaled before one backward pass, weight gradients deferred (twin of the arm above).
            PolicyGradForm::AfterAdvantages => {
                let unit = self.awr_unit_grad(mean, batch);
                let adv = self.resolve(adv);
                let (loss, weights) = self.policy_inner_loss(mean, batch, adv, head.as_ref());
                let top = self.tape.mul(unit, weights);
                // d/d out of coef mean (out - A)^2: 2 coef (out - A) / n.
                let head = head.map(|h| {
                    let f = self.tape.sub(h.out, adv);
                    let d_out = self.two_coef_over_n(&h);
                    let d_out = self.tape.mul(d_out, f);
                    (h, d_out)
                });
                let (body_grads, head_grads) =
                    self.one_backward_pass(&body_t, &trace, top, head, false);
                (loss, body_grads, head_grads)
            }
            PolicyGradForm::ByRows => {
                self.policy_grads_by_rows(mean, &body_t, &trace, head, adv, batch)
            }
        }
    }

    /// The inner policy loss per task and the AWR weights of the advantages: AWR, plus the
    /// advantage head's regression `coef mse(out, A)` where there is a head.
    fn policy_inner_loss(
        &mut self,
        mean: Var,
        batch: &BatchVars,
        adv: Var,
        head: Option<&HeadPass<'_>>,
    ) -> (Var, Var) {
        let weights = self.awr_weights(adv);
        let mut loss = self.awr(mean, batch.actions, weights);
        if let Some(h) = head {
            let reg = self.mse(h.out, adv);
            let reg = self.tape.mul(reg, h.coef);
            loss = self.tape.add(loss, reg);
        }
        (loss, weights)
    }

    /// The AWR gradient at the pre-activation of the policy's output, per unit weight:
    /// `(mean - a) (1 - mean^2) / (n var)`.
    fn awr_unit_grad(&mut self, mean: Var, batch: &BatchVars) -> Var {
        let cfg = &self.config.loss;
        let n = self.tape.shape(mean)[1] as f64;
        let var = cfg.policy_std * cfg.policy_std;
        let d = self.tape.sub(mean, batch.actions);
        let d = self.tape.scale(d, 1.0 / (n * var));
        let dm = self.tape.one_minus_sq(mean);
        self.tape.mul(d, dm)
    }

    /// `2 coef / n` per row of the head's output: the regression's gradient at the output per
    /// unit `out - A`.
    fn two_coef_over_n(&mut self, h: &HeadPass<'_>) -> Var {
        let shape = self.tape.shape(h.out);
        let n = shape[1] as f64;
        let two = vec![R::from_f64(2.0 / n); shape.iter().product()];
        let two = self.tape.constant(shape, two);
        self.tape.mul(two, h.coef)
    }

    /// One backward pass through the head (from `d_out` at its output) and the body (from
    /// `top` at its output, the head's gradient added at layer [`head_source_layer`]): the
    /// weight gradients as nodes (`on_tape`) or still to compute, each with one term.
    fn one_backward_pass(
        &mut self,
        body_t: &[Var],
        trace: &Trace,
        top: Var,
        head: Option<(HeadPass<'_>, Var)>,
        on_tape: bool,
    ) -> (LayerGrads, Option<LayerGrads>) {
        let layout = self.layout;
        let (mut extra, mut head_grads) = (None, None);
        if let Some((h, d_out)) = head {
            let (grads, d_input) =
                self.layer_grads(h.spec, &h.thetas, &h.trace, d_out, None, true, on_tape);
            let d_src = self.head_input_grad(d_input.expect("input gradient"), h.input_pre);
            extra = Some((head_source_layer(layout), d_src));
            head_grads = Some(grads);
        }
        let (body_grads, _) =
            self.layer_grads(&layout.policy, body_t, trace, top, extra, false, on_tape);
        (body_grads, head_grads)
    }

    /// [`Graph::backward`] (`on_tape`) or the pre-activation gradients of [`Graph::chain_dps`]
    /// with the weight gradients still to compute (one term each, factor 1).
    #[allow(clippy::too_many_arguments)]
    fn layer_grads(
        &mut self,
        spec: &MlpSpec,
        thetas: &[Var],
        trace: &Trace,
        d_out: Var,
        extra: Option<(usize, Var)>,
        input_grad: bool,
        on_tape: bool,
    ) -> (LayerGrads, Option<Var>) {
        if on_tape {
            let (grads, d_input) = self.backward(spec, thetas, trace, d_out, extra, input_grad);
            return (LayerGrads::Ready(grads), d_input);
        }
        let top = (spec.layers.len() - 1, d_out);
        let (dps, d_input) = self.chain_dps(spec, thetas, trace, top, extra, input_grad);
        let [t, n, _] = self.tape.shape(trace.inputs[0]);
        let ones = self.tape.constant([t, n, 1], vec![R::one(); t * n]);
        (
            LayerGrads::Deferred(deferred_jobs(&trace.inputs, &dps, ones)),
            d_input,
        )
    }

    /// The [`PolicyGradForm::ByRows`] form of [`Graph::policy_inner_grads`] (its twins: the
    /// `Tape` and `AfterAdvantages` arms there, the same gradient up to rounding). Each term of the
    /// loss has one factor per row that depends on the advantages: the AWR weight `w_i`, and
    /// `out_i - A_i` in the head's regression. The backward pass through fixed activations
    /// acts on each row alone and is linear, so the pre-activation gradients are computed for
    /// unit factors first (for the head: through the head and on into the body below the
    /// layer it reads) and scaled row by row when the advantages arrive. Only the weight
    /// gradients `x^T dp` wait for them; they are returned still to compute, so that each
    /// layer's step follows its own gradient, and the head's are never computed where the
    /// head does not step.
    fn policy_grads_by_rows(
        &mut self,
        mean: Var,
        body_t: &[Var],
        trace: &Trace,
        head: Option<HeadPass<'_>>,
        adv: &mut Advantage<'_, R>,
        batch: &BatchVars,
    ) -> (Var, LayerGrads, Option<LayerGrads>) {
        let layout = self.layout;
        let unit = self.awr_unit_grad(mean, batch);
        let top = layout.policy.layers.len() - 1;
        let (awr_dps, _) = self.chain_dps(&layout.policy, body_t, trace, (top, unit), None, false);
        // The head, per unit (out - A): 2 coef / n, into the body from layer `src` down.
        let src = head_source_layer(layout);
        let head = head.map(|h| {
            let unit = self.two_coef_over_n(&h);
            let head_top = (h.spec.layers.len() - 1, unit);
            let (head_dps, d_input) =
                self.chain_dps(h.spec, &h.thetas, &h.trace, head_top, None, true);
            let e = self.head_input_grad(d_input.expect("input gradient"), h.input_pre);
            let (body_dps, _) =
                self.chain_dps(&layout.policy, body_t, trace, (src, e), None, false);
            (h, head_dps, body_dps)
        });
        let adv = self.resolve(adv);
        let (loss, weights) =
            self.policy_inner_loss(mean, batch, adv, head.as_ref().map(|(h, ..)| h));
        let factor = head.as_ref().map(|(h, ..)| self.tape.sub(h.out, adv));
        // The weight gradients, still to compute: one job per layer (body, then head).
        let mut body_jobs: Vec<GradJob> = Vec::new();
        for (i, &dp) in awr_dps.iter().enumerate() {
            let mut terms = vec![(dp.expect("every layer"), weights)];
            if let (Some((.., body_dps)), Some(f)) = (&head, factor) {
                if i <= src {
                    terms.push((body_dps[i].expect("a layer below the head's source"), f));
                }
            }
            body_jobs.push((trace.inputs[i], terms));
        }
        let head_grads = head.zip(factor).map(|((h, head_dps, _), f)| {
            LayerGrads::Deferred(deferred_jobs(&h.trace.inputs, &head_dps, f))
        });
        (loss, LayerGrads::Deferred(body_jobs), head_grads)
    }

    /// The advantages as a node, waiting for them if they are still being computed.
    pub fn resolve(&mut self, adv: &mut Advantage<'_, R>) -> Var {
        let v = match std::mem::replace(adv, Advantage::Ready(Var(usize::MAX))) {
            Advantage::Ready(v) => v,
            Advantage::Later(shape, f) => self.tape.constant(shape, f()),
        };
        *adv = Advantage::Ready(v);
        v
    }

    /// `steps` policy steps with fixed advantages; the last head step only with `adapt_head`.
    pub fn adapt_policy(
        &mut self,
        body: &Mlp,
        head: Option<&Mlp>,
        adv: &mut Advantage<'_, R>,
        batch: &BatchVars,
        adapt_head: bool,
    ) -> (Mlp, Option<Mlp>, Vec<Var>) {
        let layout = self.layout;
        let (mut body, mut head) = (body.clone(), head.cloned());
        let mut losses = Vec::new();
        let steps = self.config.inner.steps;
        for k in 0..steps {
            let last = k + 1 == steps;
            let (loss, body_grads, head_grads) =
                self.policy_inner_grads(&body, head.as_ref(), adv, batch);
            losses.push(self.tape.detach(loss));
            let new_body = self.step_mlp_with(&layout.policy, &body, body_grads);
            head = match (&head, &layout.head, head_grads) {
                (Some(h), Some(spec), Some(g)) if !last || adapt_head => {
                    Some(self.step_mlp_with(spec, h, g))
                }
                _ => None,
            };
            body = new_body;
        }
        (body, head, losses)
    }
}

/// A model prepared for repeated adaptation.
#[derive(Clone, Debug)]
pub struct HostModel {
    layout: ModelLayout,
    config: MacawConfig,
    params: Vec<Vec<f32>>,
    /// W^wt z per layer (empty for plain layers): value, policy body, head.
    wz: super::CachedWz<f32>,
    /// Every W^wt also by blocks of columns, by parameter index (where that makes the step
    /// faster: [`column_blocks::worthwhile`]; `None` elsewhere).
    column_blocks: Vec<Option<ColumnBlocks<f32>>>,
    /// Whether the policy steps read the advantages before their backward pass
    /// ([`Graph::with_advantages_first`]; [`HostModel::with_advantages_first`]).
    advantages_first: bool,
}

/// Adapted effective parameters theta = (W*, b*) of every layer, one task.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptedThetas {
    /// Value function, per layer.
    pub value: Vec<Vec<f32>>,
    /// Policy body, per layer.
    pub policy: Vec<Vec<f32>>,
}

fn layer_wz(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<f32>],
    spec: &MlpSpec,
) -> Vec<Vec<f32>> {
    let mut g = Graph::new(layout, config, params, false);
    spec.layers
        .iter()
        .map(|l| match l.kind {
            LayerKind::WeightTransform => {
                let w = g.param(l.w);
                let z = g.param(l.z.expect("z"));
                let wz = g.tape.w_times_rows(w, z);
                g.tape.value(wz).to_vec()
            }
            LayerKind::Plain => Vec::new(),
        })
        .collect()
}

impl HostModel {
    /// Prepares a model (one pass over every W^wt, and where [`column_blocks::worthwhile`]
    /// a copy of every W^wt by blocks of columns).
    pub fn new(layout: ModelLayout, config: MacawConfig, params: Vec<Vec<f32>>) -> Self {
        let value = layer_wz(&layout, &config, &params, &layout.value);
        let policy = layer_wz(&layout, &config, &params, &layout.policy);
        let head = match &layout.head {
            Some(h) => layer_wz(&layout, &config, &params, h),
            None => Vec::new(),
        };
        let column_blocks = if column_blocks::worthwhile() {
            column_blocks::of_model(&layout, &params)
        } else {
            vec![None; params.len()]
        };
        Self {
            layout,
            config,
            params,
            wz: super::CachedWz {
                value,
                policy,
                head,
            },
            column_blocks,
            advantages_first: cfg!(target_family = "wasm"),
        }
    }

    /// The model with the policy's inner gradient computed after the advantages (`true`, the
    /// default in wasm, where one thread runs the value half first and nothing overlaps the
    /// wait) or mostly before them (`false`, the default elsewhere, where the policy half
    /// runs on the other core while the value half computes them); see
    /// [`Graph::with_advantages_first`]. Both give the same adapted parameters up to rounding.
    pub fn with_advantages_first(mut self, first: bool) -> Self {
        self.advantages_first = first;
        self
    }

    /// W^wt z of MLP `net`, per layer (empty for a plain layer).
    fn cached(&self, net: Net) -> Option<&[Vec<f32>]> {
        Some(self.wz.get(net))
    }

    /// A graph without gradients over the model's parameters and column blocks.
    fn graph(&self) -> Graph<'_, f32> {
        Graph::new(&self.layout, &self.config, &self.params, false)
            .with_column_blocks(&self.column_blocks)
            .with_advantages_first(self.advantages_first)
    }

    /// The meta-parameters' policy body thetas.
    pub fn meta_policy(&self) -> Vec<Vec<f32>> {
        let mut g = Graph::new(&self.layout, &self.config, &self.params, false);
        let body = g.initial_mlp(&self.layout.policy, self.cached(Net::Policy));
        body.layers
            .iter()
            .map(|l| g.tape.value(l.theta).to_vec())
            .collect()
    }

    /// Adapts value function and policy on one task's batch (on the pool, so that its large
    /// kernels share the cores, see [`super::parallel::halves`]). As in a meta-step, the
    /// value half and the policy half run on their own tapes, one core each: the policy half
    /// runs its forward passes and most of its backward pass while the value function adapts,
    /// then waits for the advantages (taking parts of the value half's work meanwhile). On
    /// one thread the value half runs first.
    pub fn adapt(&self, batch: &HostBatch) -> Result<AdaptedThetas, MacawError> {
        let tasks = HostTasks::from_batches(std::slice::from_ref(batch))?;
        let tasks = &tasks;
        let (value, policy) = halves(
            |[adv]: [Give<Vec<f32>>; 1]| {
                self.value_half(tasks, |a| adv.give(a), |g, _, thetas| read(g, thetas))
            },
            |[adv]: [Take<Vec<f32>>; 1]| {
                self.policy_half(
                    tasks,
                    move || adv.take(),
                    false,
                    |g, body, _| {
                        let policy = body.layers.iter().map(|l| l.theta).collect::<Vec<_>>();
                        read(g, &policy)
                    },
                )
            },
        );
        Ok(AdaptedThetas { value, policy })
    }

    /// Adapts on every task of `tasks` as [`HostModel::adapt`] does, the advantage head
    /// stepping on the last step too (as the tensor engine's `AdaptOptions::adapt_head`), and
    /// returns the adapted raw tensors of value function, policy body and head
    /// ([`Graph::raw_values`]): by parameter index, `[T, ...]` each. For the conformance
    /// output.
    pub(crate) fn adapt_raw(&self, tasks: &HostTasks<f32>) -> Vec<(usize, Vec<f32>)> {
        let t = tasks.tasks;
        let (mut value, policy) = halves(
            |[adv]: [Give<Vec<f32>>; 1]| {
                self.value_half(
                    tasks,
                    |a| adv.give(a),
                    |g, v1, _| g.raw_mlp(&self.layout.value, v1, t),
                )
            },
            |[adv]: [Take<Vec<f32>>; 1]| {
                self.policy_half(
                    tasks,
                    move || adv.take(),
                    true,
                    |g, body, head| {
                        let mut raw = g.raw_mlp(&self.layout.policy, body, t);
                        if let (Some(spec), Some(head)) = (&self.layout.head, head) {
                            raw.extend(g.raw_mlp(spec, head, t));
                        }
                        raw
                    },
                )
            },
        );
        value.extend(policy);
        value
    }

    /// The value half of an adaptation: `out` of the graph, the adapted value function's state
    /// and its thetas; on the way it gives the policy half the advantages of the batch
    /// (`adv`).
    fn value_half<T>(
        &self,
        tasks: &HostTasks<f32>,
        adv: impl FnOnce(Vec<f32>),
        out: impl FnOnce(&mut Graph<'_, f32>, &Mlp, &[Var]) -> T,
    ) -> T {
        let layout = &self.layout;
        let mut g = self.graph();
        let b = g.batch(tasks);
        let v0 = g.initial_mlp(&layout.value, self.cached(Net::Value));
        let (v1, _) = g.adapt_value(&v0, &b);
        let v1_thetas = g.thetas(&v1, false);
        let a = g.advantages(&v1_thetas, &b);
        adv(g.tape.value(a).to_vec());
        out(&mut g, &v1, &v1_thetas)
    }

    /// The policy half of an adaptation: `out` of the graph and the adapted states of policy
    /// body and head (the head's last step only with `adapt_head`), with the advantages that
    /// `adv` delivers when they are needed (the value half computes them on another thread).
    fn policy_half<'s, T>(
        &'s self,
        tasks: &HostTasks<f32>,
        adv: impl FnOnce() -> Vec<f32> + Send + 's,
        adapt_head: bool,
        out: impl FnOnce(&mut Graph<'_, f32>, &Mlp, Option<&Mlp>) -> T,
    ) -> T {
        let layout = &self.layout;
        let mut g = self.graph();
        let b = g.batch(tasks);
        let body0 = g.initial_mlp(&layout.policy, self.cached(Net::Policy));
        let head0 = layout
            .head
            .as_ref()
            .map(|h| g.initial_mlp(h, self.cached(Net::Head)));
        let mut adv = Advantage::Later([tasks.tasks, tasks.len, 1], Box::new(adv));
        let (body1, head1, _) = g.adapt_policy(&body0, head0.as_ref(), &mut adv, &b, adapt_head);
        out(&mut g, &body1, head1.as_ref())
    }
}

/// The values of some nodes of a tape.
fn read(g: &Graph<'_, f32>, vs: &[Var]) -> Vec<Vec<f32>> {
    vs.iter().map(|&v| g.tape.value(v).to_vec()).collect()
}
