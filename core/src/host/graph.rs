//! The MACAW networks, losses and inner loop on a [`Tape`]: the same mathematics as
//! [`crate::layers`], [`crate::nets`], [`crate::losses`] and [`crate::adapt`], operation for
//! operation, on host arrays. The burn implementation stays the reference; the tests check
//! that both agree.

use std::borrow::Cow;

use super::column_blocks::ColumnBlocks;
use super::direct::{self, StepInputs};
use super::kernels::Real;
use super::tape::{Arr, Tape, Var};
use crate::config::{LayerKind, LossConfig, MacawConfig, PolicyLoss};
use crate::layout::{LayerSpec, MlpSpec, ModelLayout};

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
    pub fn from_batches(batches: &[crate::HostBatch]) -> Result<Self, crate::MacawError> {
        let first = batches
            .first()
            .ok_or_else(|| crate::MacawError::Data("no task batches".into()))?;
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
                return Err(crate::MacawError::Data(format!(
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
    pub fn from_task_batch<B: burn::tensor::backend::Backend>(b: &crate::TaskBatch<B>) -> Self {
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

/// The advantages the policy steps weight by: a node, or values still being computed (by the
/// value half on another thread) with their shape.
pub enum Advantage<'c, R> {
    /// Already on the tape.
    Ready(Var),
    /// Computed when first needed.
    Later([usize; 3], Box<dyn FnOnce() -> Vec<R> + Send + 'c>),
}

/// A weight gradient still to compute (on a tape without gradients): the layer's input `x`
/// and the terms `(d_k, f_k)` of its pre-activation gradient `dp = sum_k f_k d_k`, each row of
/// `d_k` `[T, N, d]` scaled by its factor in `f_k` `[T, N, 1]`.
pub type GradJob = (Var, Vec<(Var, Var)>);

/// The weight gradients of an MLP's layers: nodes, or (on a tape without gradients) still to
/// compute, so that each layer's step can start as soon as its own gradient is ready
/// ([`Graph::step_mlp_with`]).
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
/// gradient, step sizes and column blocks.
type StepJob<'b, R> = (
    usize,
    Var,
    GradSource,
    Vec<Var>,
    Option<&'b ColumnBlocks<R>>,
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
    z: Option<Var>,
    b: Option<Var>,
    wz: Option<Var>,
    corrections: Vec<Correction>,
}

impl Layer {
    /// The state of a plain layer: its effective parameters are all there is.
    fn plain(theta: Var) -> Self {
        Self {
            theta,
            z: None,
            b: None,
            wz: None,
            corrections: Vec::new(),
        }
    }
}

/// The per-layer states of one MLP.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// One state per layer.
    pub layers: Vec<Layer>,
}

/// What the backward pass needs from the forward pass.
pub struct Trace {
    /// Input of each layer `[T, N, d_in]`.
    pub inputs: Vec<Var>,
    /// Pre-activation of each layer `[T, N, d_out]`.
    pub pre: Vec<Var>,
}

/// A tape with the model's parameters as leaves (created when first read).
pub struct Graph<'a, R: Real> {
    /// The tape.
    pub tape: Tape<'a, R>,
    /// Layout of the model.
    pub layout: &'a ModelLayout,
    /// Configuration.
    pub config: &'a MacawConfig,
    params: &'a [Vec<R>],
    column_blocks: Option<&'a [Option<ColumnBlocks<R>>]>,
    leaves: Vec<Option<Var>>,
    grad: bool,
}

impl<'a, R: Real> Graph<'a, R> {
    /// A graph over these parameters (layout order); `grad` makes them differentiable leaves.
    pub fn new(
        layout: &'a ModelLayout,
        config: &'a MacawConfig,
        params: &'a [Vec<R>],
        grad: bool,
    ) -> Self {
        Self {
            tape: Tape::new(),
            layout,
            config,
            params,
            column_blocks: None,
            leaves: vec![None; layout.tensors.len()],
            grad,
        }
    }

    /// The graph with W^wt also by blocks of columns (indexed like the parameters; `None`
    /// where a tensor has none), for the first step of a weight-transform layer on a graph
    /// without gradients ([`direct::step_values`]).
    pub fn with_column_blocks(mut self, blocks: &'a [Option<ColumnBlocks<R>>]) -> Self {
        assert_eq!(
            blocks.len(),
            self.params.len(),
            "one entry per parameter tensor"
        );
        self.column_blocks = Some(blocks);
        self
    }

    /// The leaf of parameter tensor `i` (`[1, rows, cols]`).
    pub fn param(&mut self, i: usize) -> Var {
        if let Some(v) = self.leaves[i] {
            return v;
        }
        let [r, c] = self.layout.tensors[i].shape;
        let v = self
            .tape
            .leaf(Arr::borrowed([1, r, c], &self.params[i]), self.grad);
        self.leaves[i] = Some(v);
        v
    }

    /// The parameter leaves that were read, by layout index.
    pub fn leaves(&self) -> &[Option<Var>] {
        &self.leaves
    }

    fn scalar(&mut self, v: f64) -> Var {
        self.tape.constant([1, 1, 1], vec![R::from_f64(v)])
    }

    fn first_order(&self) -> bool {
        self.config.outer.meta_gradient == crate::MetaGradient::FirstOrder
    }

    fn row_dot(&mut self, a: Var, b: Var) -> Var {
        let m = self.tape.mul(a, b);
        self.tape.sum_last(m)
    }

    /// The layer state of the meta-parameters; `cached_wz` is W^wt z computed beforehand
    /// (`[P]`; empty for none), which saves a pass over W^wt.
    pub fn initial_layer(&mut self, spec: &LayerSpec, cached_wz: Option<&'a [R]>) -> Layer {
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
                Layer {
                    theta,
                    z: Some(z),
                    b: Some(b),
                    wz: Some(wz),
                    corrections: Vec::new(),
                }
            }
            LayerKind::Plain => {
                let w = self.tape.reshape(w, [1, 1, spec.d_in * spec.d_out]);
                Layer::plain(self.tape.concat(w, b))
            }
        }
    }

    /// The meta-parameters' state of an MLP; `cached_wz` as in [`Graph::initial_layer`], per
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

    fn w_eff_t_times(&mut self, layer: &Layer, w: Var, g: Var) -> Var {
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

    /// One SGD step of a layer given `g = dL/dtheta` (`[T, 1, P]`).
    pub fn step_layer(&mut self, spec: &LayerSpec, layer: &Layer, g: Var) -> Layer {
        let first_order = self.first_order();
        let g = if first_order { self.tape.detach(g) } else { g };
        let steps = self.step_sizes(spec);
        match spec.kind {
            LayerKind::WeightTransform => {
                let w = self.param(spec.w);
                let (z, b) = (layer.z.expect("z"), layer.b.expect("b"));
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
                    self.tape.sub(layer.wz.expect("wz"), s)
                } else {
                    self.tape.w_times_rows(w, z_new)
                };
                let theta = self.assemble(wz, z_new, b_new, &corrections);
                Layer {
                    theta,
                    z: Some(z_new),
                    b: Some(b_new),
                    wz: Some(wz),
                    corrections,
                }
            }
            LayerKind::Plain => {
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
    pub fn step_mlp_with(&mut self, spec: &MlpSpec, mlp: &Mlp, grads: LayerGrads) -> Mlp {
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
            match (s.kind, l.corrections.is_empty()) {
                (LayerKind::WeightTransform, true) => {
                    let steps = self.step_sizes(s);
                    let w = self.param(s.w);
                    let blocks = self.column_blocks.and_then(|b| b[s.w].as_ref());
                    jobs.push((i, w, g, steps, blocks));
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
        let step = |&(i, w, ref g, ref steps, blocks): &StepJob<'_, R>| {
            let g = match g {
                GradSource::Node(v) => Cow::Borrowed(tape.value(*v)),
                GradSource::Job(job) => Cow::Owned(weight_grad_values(tape, job)),
            };
            let l = &mlp.layers[i];
            let var = |v: Option<Var>| {
                let v = v.expect("a weight-transform layer's state");
                (tape.value(v), tape.shape(v)[0])
            };
            let step = |k: usize| tape.value(steps[k])[0];
            let inputs = StepInputs {
                w: tape.value(w),
                p: tape.shape(w)[1],
                blocks,
                g: &g,
                z: var(l.z),
                b: var(l.b),
                wz: var(l.wz),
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
        for ((i, w, g, steps, _), (computed, out)) in jobs.into_iter().zip(outs) {
            let old = &mlp.layers[i];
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
            layers[i] = Some(Layer {
                theta: put(out.theta, p),
                z: Some(put(out.z, c)),
                b: Some(put(out.b, p)),
                wz: Some(put(out.wz, p)),
                corrections: vec![Correction {
                    g,
                    z: old.z.expect("z"),
                    coef: steps[1],
                }],
            });
        }
        Mlp {
            layers: layers
                .into_iter()
                .map(|l| l.expect("every layer"))
                .collect(),
        }
    }

    fn lerp(&mut self, a: Var, b: Var, tau: f64) -> Var {
        let a = self.tape.detach(a);
        let b = self.tape.detach(b);
        let sa = self.tape.scale(a, 1.0 - tau);
        let sb = self.tape.scale(b, tau);
        self.tape.add(sa, sb)
    }

    /// `(1 - tau) a + tau b` in raw parameters, without gradient (the target network).
    pub fn mix_mlp(&mut self, a: &Mlp, b: &Mlp, tau: f64, spec: &MlpSpec) -> Mlp {
        let mut layers = Vec::new();
        for ((la, lb), s) in a.layers.iter().zip(&b.layers).zip(&spec.layers) {
            let layer = match s.kind {
                LayerKind::WeightTransform => {
                    let z = self.lerp(la.z.expect("z"), lb.z.expect("z"), tau);
                    let wz = self.lerp(la.wz.expect("wz"), lb.wz.expect("wz"), tau);
                    let bb = self.lerp(la.b.expect("b"), lb.b.expect("b"), tau);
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
                    Layer {
                        theta,
                        z: Some(z),
                        b: Some(bb),
                        wz: Some(wz),
                        corrections,
                    }
                }
                LayerKind::Plain => Layer::plain(self.lerp(la.theta, lb.theta, tau)),
            };
            layers.push(layer);
        }
        Mlp { layers }
    }

    /// Effective parameters of an MLP, detached when `detach`.
    pub fn thetas(&mut self, mlp: &Mlp, detach: bool) -> Vec<Var> {
        mlp.layers
            .iter()
            .map(|l| {
                if detach {
                    self.tape.detach(l.theta)
                } else {
                    l.theta
                }
            })
            .collect()
    }

    /// Forward pass (ReLU between layers).
    pub fn forward(&mut self, spec: &MlpSpec, thetas: &[Var], x: Var) -> Trace {
        let n = spec.layers.len();
        let (mut inputs, mut pre) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut h = x;
        for (i, (l, &theta)) in spec.layers.iter().zip(thetas).enumerate() {
            let p = self.tape.affine(h, theta, l.d_in, l.d_out);
            inputs.push(h);
            if i + 1 < n {
                h = self.tape.relu(p);
            }
            pre.push(p);
        }
        Trace { inputs, pre }
    }

    /// Backward pass: dL/dtheta of every layer and, with `input_grad`, dL/d(input).
    pub fn backward(
        &mut self,
        spec: &MlpSpec,
        thetas: &[Var],
        trace: &Trace,
        d_out: Var,
        extra: Option<(usize, Var)>,
        input_grad: bool,
    ) -> (Vec<Var>, Option<Var>) {
        let mut grads = vec![None; spec.layers.len()];
        let top = spec.layers.len() - 1;
        let d_in = self.chain(
            spec,
            thetas,
            trace,
            (top, d_out),
            extra,
            input_grad,
            |g, i, dp| {
                grads[i] = Some(g.tape.param_grad(trace.inputs[i], dp));
            },
        );
        (
            grads.into_iter().map(|g| g.expect("visited")).collect(),
            d_in,
        )
    }

    /// The backward chain through layers `top.0` down to 0, from the gradient `top.1` of layer
    /// `top.0`'s pre-activation: calls `each(self, i, dp_i)` with the gradient of each layer's
    /// pre-activation (`extra` added at its layer), and returns dL/d(input) with `input_grad`.
    #[allow(clippy::too_many_arguments)]
    fn chain(
        &mut self,
        spec: &MlpSpec,
        thetas: &[Var],
        trace: &Trace,
        (top, mut d_pre): (usize, Var),
        extra: Option<(usize, Var)>,
        input_grad: bool,
        mut each: impl FnMut(&mut Self, usize, Var),
    ) -> Option<Var> {
        for i in (0..=top).rev() {
            let l = &spec.layers[i];
            if let Some((j, g)) = extra {
                if j == i {
                    d_pre = self.tape.add(d_pre, g);
                }
            }
            each(self, i, d_pre);
            if i == 0 {
                return input_grad.then(|| self.tape.back_w(d_pre, thetas[i], l.d_in, l.d_out));
            }
            let d_h = self.tape.back_w(d_pre, thetas[i], l.d_in, l.d_out);
            d_pre = self.tape.mask_pos(d_h, trace.pre[i - 1]);
        }
        None
    }

    /// The pre-activation gradients of layers `top.0` down to 0 (indexed by layer; `None`
    /// above `top.0`) and, with `input_grad`, the input's, as in [`Graph::chain`].
    fn chain_dps(
        &mut self,
        spec: &MlpSpec,
        thetas: &[Var],
        trace: &Trace,
        top: (usize, Var),
        input_grad: bool,
    ) -> (Vec<Option<Var>>, Option<Var>) {
        let mut dps = vec![None; spec.layers.len()];
        let d_in = self.chain(spec, thetas, trace, top, None, input_grad, |_, i, dp| {
            dps[i] = Some(dp);
        });
        (dps, d_in)
    }

    /// Value V(obs) `[T, N, 1]`.
    pub fn value(&mut self, thetas: &[Var], obs: Var) -> Var {
        let spec = &self.layout.value;
        let t = self.forward(spec, thetas, obs);
        *t.pre.last().expect("a layer")
    }

    /// Mean squared error per task `[T, 1, 1]`.
    pub fn mse(&mut self, pred: Var, target: Var) -> Var {
        let d = self.tape.sub(pred, target);
        let s = self.tape.square(d);
        self.tape.task_mean(s)
    }

    fn mse_grad(&mut self, pred: Var, target: Var) -> Var {
        let n = self.tape.shape(pred)[1] as f64;
        let d = self.tape.sub(pred, target);
        self.tape.scale(d, 2.0 / n)
    }

    /// AWR loss per task `[T, 1, 1]` with constant weights `[T, N, 1]`.
    pub fn awr(&mut self, mean: Var, act: Var, weights: Var) -> Var {
        let cfg = &self.config.loss;
        let k = self.tape.shape(act)[2] as f64;
        let var = cfg.policy_std * cfg.policy_std;
        let log_norm = k * (cfg.policy_std.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln());
        let d = self.tape.sub(act, mean);
        let sq = self.tape.square(d);
        let sq = self.tape.sum_last(sq);
        let sq = self.tape.scale(sq, 1.0 / (2.0 * var));
        let ln = self.scalar(log_norm);
        let neg_log_prob = self.tape.add(sq, ln);
        let w = self.tape.mul(neg_log_prob, weights);
        self.tape.task_mean(w)
    }

    fn awr_grad(&mut self, mean: Var, act: Var, weights: Var) -> Var {
        let cfg = &self.config.loss;
        let n = self.tape.shape(mean)[1] as f64;
        let var = cfg.policy_std * cfg.policy_std;
        let d = self.tape.sub(mean, act);
        let dw = self.tape.mul(d, weights);
        self.tape.scale(dw, 1.0 / (n * var))
    }

    /// AWR weights of advantages `[T, N, 1]` (constant).
    pub fn awr_weights(&mut self, adv: Var) -> Var {
        let shape = self.tape.shape(adv);
        let w = awr_weights(self.tape.value(adv), shape[0], shape[1], &self.config.loss);
        self.tape.constant(shape, w)
    }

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

    /// R + terminal_discount V(terminal_obs) with the given value thetas: `[T, N, 1]`.
    pub fn bootstrapped_return(&mut self, value: &[Var], batch: &BatchVars) -> Var {
        let v_term = self.value(value, batch.terminal_obs);
        let dv = self.tape.mul(batch.terminal_discount, v_term);
        self.tape.add(batch.mc_return, dv)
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

    /// Policy mean tanh(body(obs)) and the body's trace.
    pub fn policy_mean(&mut self, body: &[Var], obs: Var) -> (Var, Trace) {
        let trace = self.forward(&self.layout.policy, body, obs);
        let out = *trace.pre.last().expect("a layer");
        (self.tape.tanh(out), trace)
    }

    /// Inner policy loss and its gradients (body, head; on a tape without gradients still to
    /// compute, see [`LayerGrads`]). The forward passes of body and head run before the
    /// advantages are read, so a pending advantage can still be on its way.
    pub fn policy_inner_grads(
        &mut self,
        body: &Mlp,
        head: Option<&Mlp>,
        adv: &mut Advantage<'_, R>,
        batch: &BatchVars,
    ) -> (Var, LayerGrads, Option<LayerGrads>) {
        let first_order = self.first_order();
        let layout = self.layout;
        let body_t = self.thetas(body, first_order);
        let (mean, trace) = self.policy_mean(&body_t, batch.obs);
        let src = layout.policy.layers.len() - 2;
        let head_fwd = match (&layout.head, head) {
            (Some(head_spec), Some(head)) => {
                let head_t = self.thetas(head, first_order);
                let input_pre = self.tape.concat(trace.pre[src], batch.actions);
                let input = self.tape.relu(input_pre);
                let head_trace = self.forward(head_spec, &head_t, input);
                Some((head_spec, head_t, input_pre, head_trace))
            }
            _ => None,
        };
        if !self.grad {
            return self.policy_grads_by_rows(mean, &body_t, &trace, head_fwd, adv, batch);
        }
        let adv = self.resolve(adv);
        let weights = self.awr_weights(adv);
        let mut loss = self.awr(mean, batch.actions, weights);
        let d_mean = self.awr_grad(mean, batch.actions, weights);
        let dm = self.tape.one_minus_sq(mean);
        let d_pre = self.tape.mul(d_mean, dm);
        let (mut extra, mut head_grads) = (None, None);
        if let (Some((head_spec, head_t, input_pre, head_trace)), Some(coef_idx)) =
            (head_fwd, layout.adv_coef)
        {
            let out = *head_trace.pre.last().expect("a layer");
            let raw = self.param(coef_idx);
            let mut coef = self.tape.softplus(raw);
            if first_order {
                coef = self.tape.detach(coef);
            }
            let reg = self.mse(out, adv);
            let reg = self.tape.mul(reg, coef);
            loss = self.tape.add(loss, reg);
            let d_out = self.mse_grad(out, adv);
            let d_out = self.tape.mul(d_out, coef);
            let (grads, d_input) =
                self.backward(head_spec, &head_t, &head_trace, d_out, None, true);
            let d_input = d_input.expect("input gradient");
            let d_input_pre = self.tape.mask_pos(d_input, input_pre);
            let width = layout.policy.layers[src].d_out;
            extra = Some((src, self.tape.narrow(d_input_pre, 0, width)));
            head_grads = Some(grads);
        }
        let (body_grads, _) = self.backward(&layout.policy, &body_t, &trace, d_pre, extra, false);
        let head_grads = head_grads.map(LayerGrads::Ready);
        (loss, LayerGrads::Ready(body_grads), head_grads)
    }

    /// The inner policy loss and gradients as [`Graph::policy_inner_grads`] computes them,
    /// for a tape without gradients (adaptation), with most of the backward pass done before
    /// the advantages are read. Each term of the loss has one factor per row that depends on
    /// the advantages: the AWR weight `w_i`, and `out_i - A_i` in the head's regression. The
    /// backward pass through fixed activations acts on each row alone and is linear, so the
    /// pre-activation gradients are computed for unit factors first (for the head: through
    /// the head and on into the body below the layer it reads) and scaled row by row when the
    /// advantages arrive. Only the weight gradients `x^T dp` wait for them; they are returned
    /// still to compute, so that each layer's step follows its own gradient, and the head's are
    /// never computed where the head does not step.
    fn policy_grads_by_rows(
        &mut self,
        mean: Var,
        body_t: &[Var],
        trace: &Trace,
        head_fwd: Option<(&'a MlpSpec, Vec<Var>, Var, Trace)>,
        adv: &mut Advantage<'_, R>,
        batch: &BatchVars,
    ) -> (Var, LayerGrads, Option<LayerGrads>) {
        let layout = self.layout;
        let cfg = &self.config.loss;
        let n = self.tape.shape(mean)[1] as f64;
        let var = cfg.policy_std * cfg.policy_std;
        // AWR, per unit weight: (mean - a) (1 - mean^2) / (n var).
        let d = self.tape.sub(mean, batch.actions);
        let d = self.tape.scale(d, 1.0 / (n * var));
        let dm = self.tape.one_minus_sq(mean);
        let unit = self.tape.mul(d, dm);
        let top = layout.policy.layers.len() - 1;
        let (awr_dps, _) = self.chain_dps(&layout.policy, body_t, trace, (top, unit), false);
        // The head, per unit (out - A): 2 coef / n, into the body from layer `src` down.
        let src = top - 1;
        let head = match (head_fwd, layout.adv_coef) {
            (Some((spec, head_t, input_pre, head_trace)), Some(coef_idx)) => {
                let out = *head_trace.pre.last().expect("a layer");
                let raw = self.param(coef_idx);
                let coef = self.tape.softplus(raw);
                let shape = self.tape.shape(out);
                let ones = vec![R::from_f64(2.0 / n); shape.iter().product()];
                let ones = self.tape.constant(shape, ones);
                let unit = self.tape.mul(ones, coef);
                let head_top = (spec.layers.len() - 1, unit);
                let (head_dps, d_input) =
                    self.chain_dps(spec, &head_t, &head_trace, head_top, true);
                let d_input_pre = self
                    .tape
                    .mask_pos(d_input.expect("input gradient"), input_pre);
                let width = layout.policy.layers[src].d_out;
                let e = self.tape.narrow(d_input_pre, 0, width);
                let (body_dps, _) = self.chain_dps(&layout.policy, body_t, trace, (src, e), false);
                Some((out, coef, head_trace, head_dps, body_dps))
            }
            _ => None,
        };
        let adv = self.resolve(adv);
        let weights = self.awr_weights(adv);
        let mut loss = self.awr(mean, batch.actions, weights);
        let factor = head.as_ref().map(|(out, ..)| self.tape.sub(*out, adv));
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
        let body_grads = LayerGrads::Deferred(body_jobs);
        let mut head_grads = None;
        if let (Some((out, coef, head_trace, head_dps, _)), Some(f)) = (head, factor) {
            let reg = self.mse(out, adv);
            let reg = self.tape.mul(reg, coef);
            loss = self.tape.add(loss, reg);
            let jobs = head_dps
                .iter()
                .enumerate()
                .map(|(i, dp)| (head_trace.inputs[i], vec![(dp.expect("every layer"), f)]))
                .collect();
            head_grads = Some(LayerGrads::Deferred(jobs));
        }
        (loss, body_grads, head_grads)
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

/// AWR weights exp(min((A - mean) / (std + eps) / T, ln max)) per task (all ones for the
/// maximum-likelihood loss), as [`crate::losses::awr_weights`].
pub fn awr_weights<R: Real>(adv: &[R], tasks: usize, n: usize, cfg: &LossConfig) -> Vec<R> {
    if cfg.policy_loss == PolicyLoss::MaximumLikelihood {
        return vec![R::one(); adv.len()];
    }
    let mut out = Vec::with_capacity(adv.len());
    let cap = R::from_f64(cfg.awr_max_weight.ln());
    for t in 0..tasks {
        let a = &adv[t * n..(t + 1) * n];
        let mean = super::kernels::sum(a) / R::from_f64(n as f64);
        let mut ss = R::zero();
        for &v in a {
            ss += (v - mean) * (v - mean);
        }
        let var = ss / R::from_f64((n.max(2) - 1) as f64);
        let std = var.sqrt() + R::from_f64(cfg.awr_std_eps);
        let temp = R::from_f64(cfg.awr_temperature);
        for &v in a {
            let x = (v - mean) / std / temp;
            let x = if x < cap { x } else { cap };
            out.push(x.exp());
        }
    }
    out
}
