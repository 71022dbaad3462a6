//! Forward and backward passes of the MLPs on the host engine, over effective parameters
//! theta, for several tasks at once: the value function, the policy mean and the advantage
//! head's input. The twin of [`crate::nets`].

use super::graph::Graph;
use super::kernels::Real;
use super::layers::Mlp;
use super::tape::Var;
use crate::layout::{MlpSpec, ModelLayout};

/// What the backward pass needs from the forward pass.
pub struct Trace {
    /// Input of each layer `[T, N, d_in]`.
    pub inputs: Vec<Var>,
    /// Pre-activation of each layer `[T, N, d_out]`.
    pub pre: Vec<Var>,
}

impl<'a, R: Real> Graph<'a, R> {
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
    pub(super) fn chain(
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
    /// above `top.0`) and, with `input_grad`, the input's, as in [`Graph::chain`] (with its
    /// `extra` gradient added at a lower layer).
    pub(super) fn chain_dps(
        &mut self,
        spec: &MlpSpec,
        thetas: &[Var],
        trace: &Trace,
        top: (usize, Var),
        extra: Option<(usize, Var)>,
        input_grad: bool,
    ) -> (Vec<Option<Var>>, Option<Var>) {
        let mut dps = vec![None; spec.layers.len()];
        let d_in = self.chain(spec, thetas, trace, top, extra, input_grad, |_, i, dp| {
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

    /// Policy mean tanh(body(obs)) and the body's trace.
    pub fn policy_mean(&mut self, body: &[Var], obs: Var) -> (Var, Trace) {
        let trace = self.forward(&self.layout.policy, body, obs);
        let out = *trace.pre.last().expect("a layer");
        (self.tape.tanh(out), trace)
    }

    /// The advantage head's input relu(h_src ++ actions) from the policy body's trace
    /// (`h_src` the pre-activation of the body's layer [`head_source_layer`]), with its
    /// pre-activation: `(pre, input)`.
    pub(crate) fn head_input(&mut self, body: &Trace, actions: Var) -> (Var, Var) {
        let src = head_source_layer(self.layout);
        let pre = self.tape.concat(body.pre[src], actions);
        (pre, self.tape.relu(pre))
    }

    /// The gradient that reaches the body's layer [`head_source_layer`] pre-activation from the
    /// gradient of the head's input (through its ReLU; the actions' part is dropped).
    pub(super) fn head_input_grad(&mut self, d_input: Var, input_pre: Var) -> Var {
        let src = head_source_layer(self.layout);
        let d_input_pre = self.tape.mask_pos(d_input, input_pre);
        let width = self.layout.policy.layers[src].d_out;
        self.tape.narrow(d_input_pre, 0, width)
    }
}

/// The body layer whose pre-activation the advantage head reads (the last hidden one), as
/// [`crate::nets::head_source_layer`].
pub(crate) fn head_source_layer(layout: &ModelLayout) -> usize {
    layout.policy.layers.len() - 2
}
