//! Weight-transform and plain layers on the host engine: the layer states of the
//! meta-parameters, one SGD step of a layer or an MLP (on adaptation's graph, the first step
//! of a weight-transform layer outside the tape: `direct::step_values`), and the
//! soft update of the target network. The twin of [`crate::layers`] (with the MLP states of
//! [`crate::nets::MlpState`]).

use std::borrow::Cow;

use super::column_blocks::ColumnBlocks;
use super::direct::{self, StepInputs};
use super::graph::Graph;
use super::kernels::Real;
use super::tape::{Arr, Tape, Var};
use crate::config::LayerKind;
use crate::layout::{LayerSpec, MlpSpec};

/// One rank-one correction `-coef g^T z` of W^wt.
#[derive(Clone, Copy, Debug)]
struct Correction {
    g: Var,
    z: Var,
    coef: Var,
}

/// The state of one layer during adaptation (see [`crate::layers::LayerState`]).
#[derive(Clone, Debug)]
pub struct Layer {
    /// Effective parameters `[T or 1, 1, P]`.
    pub theta: Var,
    /// What the layer's kind keeps besides theta.
    kind: KindState,
}

/// A layer's state besides theta, by kind.
#[derive(Clone, Debug)]
enum KindState {
    /// A plain layer: its effective parameters are all there is.
    Plain,
    /// A weight-transform layer.
    WeightTransform(WtState),
}

/// The state of a weight-transform layer besides theta.
#[derive(Clone, Debug)]
struct WtState {
    /// z, `[T or 1, 1, c]`.
    z: Var,
    /// b^wt, `[T or 1, 1, P]`.
    b: Var,
    /// W^wt z with the meta-parameters' W^wt, `[T or 1, 1, P]`.
    wz: Var,
    /// The rank-one corrections of W^wt, one per step taken.
    corrections: Vec<Correction>,
}

impl Layer {
    /// The state of a plain layer.
    fn plain(theta: Var) -> Self {
        Self {
            theta,
            kind: KindState::Plain,
        }
    }

    /// The state of a weight-transform layer.
    fn weight_transform(theta: Var, state: WtState) -> Self {
        Self {
            theta,
            kind: KindState::WeightTransform(state),
        }
    }
}

/// The per-layer states of one MLP.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// One state per layer.
    pub layers: Vec<Layer>,
}

/// A weight gradient still to compute (on a tape without gradients): the layer's input `x`
/// and the terms `(d_k, f_k)` of its pre-activation gradient `dp = sum_k f_k d_k`, each row of
/// `d_k` `[T, N, d]` scaled by its factor in `f_k` `[T, N, 1]`.
pub(crate) type GradJob = (Var, Vec<(Var, Var)>);

/// The weight gradients of an MLP's layers: nodes, or (on a tape without gradients) still to
/// compute, so that each layer's step can start as soon as its own gradient is ready
/// (`Graph::step_mlp_with`).
pub enum LayerGrads {
    /// On the tape.
    Ready(Vec<Var>),
    /// To compute, one job per layer.
    Deferred(Vec<GradJob>),
}

/// One layer's gradient in [`Graph::step_mlp_values`].
enum GradSource {
    Node(Var),
    Job(GradJob),
}

/// A first step of a weight-transform layer outside the tape: the layer's index, its W^wt,
/// gradient, step sizes, column blocks and z, b^wt and W^wt z before the step.
type StepJob<'b, R> = (
    usize,
    Var,
    GradSource,
    Vec<Var>,
    Option<&'b ColumnBlocks<R>>,
    [Var; 3],
);

/// The values `[x^T dp ; sum dp]` of a [`GradJob`].
fn weight_grad_values<R: Real>(tape: &Tape<'_, R>, (x, terms): &GradJob) -> Vec<R> {
    let [t, n, d_in] = tape.shape(*x);
    let terms: Vec<(&[R], &[R])> = terms
        .iter()
        .map(|&(d, f)| (tape.value(d), tape.value(f)))
        .collect();
    let dp = direct::rows_scaled(&terms);
    super::tape::param_grad_values(tape.value(*x), &dp, t, n, d_in)
}

impl<'a, R: Real> Graph<'a, R> {
    /// The layer state of the meta-parameters; `cached_wz` is W^wt z computed beforehand
    /// (`[P]`; empty for none), which saves a pass over W^wt.
    pub(crate) fn initial_layer(&mut self, spec: &LayerSpec, cached_wz: Option<&'a [R]>) -> Layer {
        let w = self.param(spec.w);
        let b = self.param(spec.b);
        match spec.kind {
            LayerKind::WeightTransform => {
                let z = self.param(spec.z.expect("weight-transform layer has z"));
                let wz = match cached_wz.filter(|v| !v.is_empty()) {
                    Some(v) if !self.grad => {
                        self.tape.leaf(Arr::borrowed([1, 1, v.len()], v), false)
                    }
                    Some(v) => self.tape.w_times_row_known(w, z, v),
                    None => self.tape.w_times_rows(w, z),
                };
                let theta = self.tape.add(wz, b);
                let corrections = Vec::new();
                Layer::weight_transform(
                    theta,
                    WtState {
                        z,
                        b,
                        wz,
                        corrections,
                    },
                )
            }
            LayerKind::Plain => {
                let w = self.tape.reshape(w, [1, 1, spec.d_in * spec.d_out]);
                Layer::plain(self.tape.concat(w, b))
            }
        }
    }

    /// The meta-parameters' state of an MLP; `cached_wz` as in `Graph::initial_layer`, per
    /// layer.
    pub fn initial_mlp(&mut self, spec: &MlpSpec, cached_wz: Option<&'a [Vec<R>]>) -> Mlp {
        let layers = spec
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let cached = cached_wz.and_then(|c| c.get(i)).map(Vec::as_slice);
                self.initial_layer(l, cached)
            })
            .collect();
        Mlp { layers }
    }

    /// Step sizes softplus(raw) of a layer, each `[1, 1, 1]`.
    fn step_sizes(&mut self, spec: &LayerSpec) -> Vec<Var> {
        let raw = self.param(spec.step);
        let sp = self.tape.softplus(raw);
        let n = self.tape.shape(sp)[2];
        (0..n).map(|i| self.tape.narrow(sp, i, 1)).collect()
    }

    fn w_eff_t_times(&mut self, layer: &WtState, w: Var, g: Var) -> Var {
        let mut m = self.tape.g_times_w(w, g);
        for c in &layer.corrections {
            let d = self.row_dot(c.g, g);
            let zd = self.tape.mul(c.z, d);
            let s = self.tape.mul(zd, c.coef);
            m = self.tape.sub(m, s);
        }
        m
    }

    fn assemble(&mut self, wz: Var, z: Var, b: Var, corrections: &[Correction]) -> Var {
        let mut theta = self.tape.add(wz, b);
        for c in corrections {
            let d = self.row_dot(c.z, z);
            let s = self.tape.mul(d, c.coef);
            let gs = self.tape.mul(c.g, s);
            theta = self.tape.sub(theta, gs);
        }
        theta
    }

    /// One SGD step of a layer given `g = dL/dtheta` (`[T, 1, P]`). On a tape without
    /// gradients, a weight-transform layer's first step is computed by its twin
    /// `direct::step_values` instead (outside the tape, see `Graph::step_mlp_with`).
    pub fn step_layer(&mut self, spec: &LayerSpec, layer: &Layer, g: Var) -> Layer {
        let first_order = self.first_order();
        let g = if first_order { self.tape.detach(g) } else { g };
        let steps = self.step_sizes(spec);
        match &layer.kind {
            KindState::WeightTransform(layer) => {
                let w = self.param(spec.w);
                let (z, b) = (layer.z, layer.b);
                let (a_z, a_w, a_b) = (steps[0], steps[1], steps[2]);
                let mut dz = self.w_eff_t_times(layer, w, g);
                let mut z_old = z;
                if first_order {
                    dz = self.tape.detach(dz);
                    z_old = self.tape.detach(z_old);
                }
                let dza = self.tape.mul(dz, a_z);
                let z_new = self.tape.sub(z, dza);
                let gb = self.tape.mul(g, a_b);
                let b_new = self.tape.sub(b, gb);
                let mut corrections = layer.corrections.clone();
                corrections.push(Correction {
                    g,
                    z: z_old,
                    coef: a_w,
                });
                let wz = if first_order {
                    // W z' = W z - a_z W dz with dz a constant: the backward pass then needs no
                    // product with W for z' (the sum over tasks reaches z through W z).
                    let wdz = self.tape.w_times_rows(w, dz);
                    let s = self.tape.mul(wdz, a_z);
                    self.tape.sub(layer.wz, s)
                } else {
                    self.tape.w_times_rows(w, z_new)
                };
                let theta = self.assemble(wz, z_new, b_new, &corrections);
                let (z, b) = (z_new, b_new);
                Layer::weight_transform(
                    theta,
                    WtState {
                        z,
                        b,
                        wz,
                        corrections,
                    },
                )
            }
            KindState::Plain => {
                let nw = spec.d_in * spec.d_out;
                let gw = self.tape.narrow(g, 0, nw);
                let gw = self.tape.mul(gw, steps[0]);
                let gb = self.tape.narrow(g, nw, spec.d_out);
                let gb = self.tape.mul(gb, steps[1]);
                let upd = self.tape.concat(gw, gb);
                Layer::plain(self.tape.sub(layer.theta, upd))
            }
        }
    }

    /// One SGD step of every layer of an MLP.
    pub fn step_mlp(&mut self, spec: &MlpSpec, mlp: &Mlp, grads: &[Var]) -> Mlp {
        self.step_mlp_with(spec, mlp, LayerGrads::Ready(grads.to_vec()))
    }

    /// One SGD step of every layer of an MLP, with gradients that may still be to compute: on
    /// a tape without gradients, each weight-transform layer's first step then follows its
    /// own gradient in one part that either core takes.
    pub(crate) fn step_mlp_with(&mut self, spec: &MlpSpec, mlp: &Mlp, grads: LayerGrads) -> Mlp {
        if !self.grad {
            let sources = match grads {
                LayerGrads::Ready(g) => g.into_iter().map(GradSource::Node).collect(),
                LayerGrads::Deferred(jobs) => jobs.into_iter().map(GradSource::Job).collect(),
            };
            return self.step_mlp_values(spec, mlp, sources);
        }
        let LayerGrads::Ready(grads) = grads else {
            unreachable!("deferred gradients come only from a tape without gradients");
        };
        let layers = spec
            .layers
            .iter()
            .zip(&mlp.layers)
            .zip(grads)
            .map(|((s, l), g)| self.step_layer(s, l, g))
            .collect();
        Mlp { layers }
    }

    /// [`Graph::step_mlp`] on a tape without gradients (adaptation). The first step of a
    /// weight-transform layer (no corrections yet) is computed outside the tape
    /// ([`direct::step_values`]), layer by layer as parts that the cores share, so that the
    /// passes over different W^wt run side by side; a gradient still to compute is computed
    /// in its layer's part, right before the step. Other layers step on the tape.
    fn step_mlp_values(&mut self, spec: &MlpSpec, mlp: &Mlp, grads: Vec<GradSource>) -> Mlp {
        let mut layers: Vec<Option<Layer>> = vec![None; spec.layers.len()];
        let mut jobs = Vec::new();
        for (i, ((s, l), g)) in spec.layers.iter().zip(&mlp.layers).zip(grads).enumerate() {
            match &l.kind {
                KindState::WeightTransform(st) if st.corrections.is_empty() => {
                    let steps = self.step_sizes(s);
                    let w = self.param(s.w);
                    let blocks = self.column_blocks.and_then(|b| b[s.w].as_ref());
                    jobs.push((i, w, g, steps, blocks, [st.z, st.b, st.wz]));
                }
                _ => {
                    let g = match g {
                        GradSource::Node(v) => v,
                        GradSource::Job(job) => self.weight_grads(&[job])[0],
                    };
                    layers[i] = Some(self.step_layer(s, l, g));
                }
            }
        }
        let first_order = self.first_order();
        let tape = &self.tape;
        let step = |&(_, w, ref g, ref steps, blocks, [z, b, wz]): &StepJob<'_, R>| {
            let g = match g {
                GradSource::Node(v) => Cow::Borrowed(tape.value(*v)),
                GradSource::Job(job) => Cow::Owned(weight_grad_values(tape, job)),
            };
            let var = |v: Var| (tape.value(v), tape.shape(v)[0]);
            let step = |k: usize| tape.value(steps[k])[0];
            let inputs = StepInputs {
                w: tape.value(w),
                p: tape.shape(w)[1],
                blocks,
                g: &g,
                z: var(z),
                b: var(b),
                wz: var(wz),
                steps: [step(0), step(1), step(2)],
                first_order,
            };
            let out = direct::step_values(&inputs);
            // A gradient computed here becomes a node below (the step's correction needs it).
            let computed = match g {
                Cow::Owned(values) => Some(values),
                Cow::Borrowed(_) => None,
            };
            (computed, out)
        };
        let costs: Vec<usize> = jobs.iter().map(|j| tape.value(j.1).len()).collect();
        let outs = super::parallel::map_largest_first(&jobs, &costs, step);
        for ((i, w, g, steps, _, [z_old, ..]), (computed, out)) in jobs.into_iter().zip(outs) {
            let p = self.tape.shape(w)[1];
            let t = out.theta.len() / p;
            let g = match (g, computed) {
                (GradSource::Node(v), _) => v,
                (_, Some(values)) => self.tape.constant([t, 1, p], values),
                (GradSource::Job(_), None) => {
                    unreachable!("a job's gradient is computed in its part")
                }
            };
            let c = out.z.len() / t;
            let mut put = |v: Vec<R>, width: usize| self.tape.constant([t, 1, width], v);
            let theta = put(out.theta, p);
            let state = WtState {
                z: put(out.z, c),
                b: put(out.b, p),
                wz: put(out.wz, p),
                corrections: vec![Correction {
                    g,
                    z: z_old,
                    coef: steps[1],
                }],
            };
            layers[i] = Some(Layer::weight_transform(theta, state));
        }
        Mlp {
            layers: layers
                .into_iter()
                .map(|l| l.expect("every layer"))
                .collect(),
        }
    }

    /// The raw tensors of a layer's state for `tasks` tasks, each with its parameter index and
    /// its values `[T, ...]` in the parameter's layout: z, the effective W^wt (the
    /// meta-parameters' W^wt less every rank-one correction) and b^wt of a weight-transform
    /// layer, W and b of a plain one. What [`crate::layers::LayerState::raw`] gives; read from
    /// the tape's values, for the conformance output, never on a hot path.
    pub(crate) fn raw_values(
        &mut self,
        spec: &LayerSpec,
        layer: &Layer,
        tasks: usize,
    ) -> Vec<(usize, Vec<R>)> {
        // Row `t` of a `[T or 1, 1, width]` node.
        fn row<'v, R: Real>(tape: &'v Tape<'_, R>, v: Var, t: usize) -> &'v [R] {
            let [rows, _, width] = tape.shape(v);
            let values = tape.value(v);
            let r = if rows == 1 { 0 } else { t };
            &values[r * width..(r + 1) * width]
        }
        let every_task = |tape: &Tape<'_, R>, v: Var| -> Vec<R> {
            (0..tasks).flat_map(|t| row(tape, v, t).to_vec()).collect()
        };
        match &layer.kind {
            KindState::WeightTransform(state) => {
                let w = self.param(spec.w);
                let tape = &self.tape;
                let (w, [_, p, c]) = (tape.value(w), tape.shape(w));
                let mut w_eff = Vec::with_capacity(tasks * p * c);
                for t in 0..tasks {
                    let mut wt = w.to_vec();
                    for corr in &state.corrections {
                        let (g, z) = (row(tape, corr.g, t), row(tape, corr.z, t));
                        let coef = tape.value(corr.coef)[0];
                        for (i, &gi) in g.iter().enumerate() {
                            for (j, &zj) in z.iter().enumerate() {
                                wt[i * c + j] -= gi * zj * coef;
                            }
                        }
                    }
                    w_eff.extend(wt);
                }
                vec![
                    (spec.z.expect("z"), every_task(tape, state.z)),
                    (spec.w, w_eff),
                    (spec.b, every_task(tape, state.b)),
                ]
            }
            KindState::Plain => {
                let nw = spec.d_in * spec.d_out;
                let theta = every_task(&self.tape, layer.theta);
                let width = nw + spec.d_out;
                let (w, b) = theta
                    .chunks(width)
                    .map(|r| (r[..nw].to_vec(), r[nw..].to_vec()))
                    .unzip::<_, _, Vec<_>, Vec<_>>();
                vec![(spec.w, w.concat()), (spec.b, b.concat())]
            }
        }
    }

    /// [`Graph::raw_values`] of every layer of an MLP.
    pub(crate) fn raw_mlp(
        &mut self,
        spec: &MlpSpec,
        mlp: &Mlp,
        tasks: usize,
    ) -> Vec<(usize, Vec<R>)> {
        spec.layers
            .iter()
            .zip(&mlp.layers)
            .flat_map(|(s, l)| self.raw_values(s, l, tasks))
            .collect()
    }

    fn lerp(&mut self, a: Var, b: Var, tau: f64) -> Var {
        let a = self.tape.detach(a);
        let b = self.tape.detach(b);
        let sa = self.tape.scale(a, 1.0 - tau);
        let sb = self.tape.scale(b, tau);
        self.tape.add(sa, sb)
    }

    /// `(1 - tau) a + tau b` in raw parameters, without gradient (the target network).
    pub(crate) fn mix_mlp(&mut self, a: &Mlp, b: &Mlp, tau: f64, spec: &MlpSpec) -> Mlp {
        let mut layers = Vec::new();
        for ((la, lb), s) in a.layers.iter().zip(&b.layers).zip(&spec.layers) {
            let layer = match (&la.kind, &lb.kind) {
                (KindState::WeightTransform(la), KindState::WeightTransform(lb)) => {
                    let z = self.lerp(la.z, lb.z, tau);
                    let wz = self.lerp(la.wz, lb.wz, tau);
                    let bb = self.lerp(la.b, lb.b, tau);
                    let mut corrections = Vec::new();
                    for (cs, f) in [(&la.corrections, 1.0 - tau), (&lb.corrections, tau)] {
                        for c in cs.iter() {
                            let coef = self.tape.detach(c.coef);
                            corrections.push(Correction {
                                g: self.tape.detach(c.g),
                                z: self.tape.detach(c.z),
                                coef: self.tape.scale(coef, f),
                            });
                        }
                    }
                    let theta = self.assemble(wz, z, bb, &corrections);
                    Layer::weight_transform(
                        theta,
                        WtState {
                            z,
                            b: bb,
                            wz,
                            corrections,
                        },
                    )
                }
                (KindState::Plain, KindState::Plain) => {
                    Layer::plain(self.lerp(la.theta, lb.theta, tau))
                }
                _ => panic!("the two states differ in kind (the layout: {:?})", s.kind),
            };
            layers.push(layer);
        }
        Mlp { layers }
    }

    /// The weight gradients of [`GradJob`]s as constants (only on a tape without gradients),
    /// layer by layer as parts that the cores share (see
    /// [`super::parallel::map_largest_first`]).
    fn weight_grads(&mut self, jobs: &[GradJob]) -> Vec<Var> {
        assert!(!self.grad, "weight_grads makes constants");
        let tape = &self.tape;
        let cost = |j: &GradJob| tape.value(j.0).len() * tape.shape(j.1[0].0)[2];
        let costs: Vec<usize> = jobs.iter().map(cost).collect();
        let values =
            super::parallel::map_largest_first(jobs, &costs, |j| weight_grad_values(tape, j));
        jobs.iter()
            .zip(values)
            .map(|(j, v)| {
                let t = self.tape.shape(j.0)[0];
                self.tape.constant([t, 1, v.len() / t], v)
            })
            .collect()
    }
}
