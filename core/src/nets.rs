//! Forward and backward passes of the MLPs over effective parameters theta, for several tasks
//! at once. The backward pass is written out (it is the inner loop's gradient), so that the
//! outer loop's autodiff differentiates through plain tensor operations, and adaptation needs
//! no autodiff at all.

use burn::tensor::activation::relu;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::layers::LayerState;
use crate::layout::{LayerSpec, MlpSpec, ModelLayout};
use crate::params::Params;

/// The per-layer states of one MLP.
#[derive(Clone, Debug)]
pub struct MlpState<B: Backend> {
    /// One state per layer.
    pub layers: Vec<LayerState<B>>,
}

impl<B: Backend> MlpState<B> {
    /// The meta-parameters' state.
    pub fn initial(spec: &MlpSpec, params: &Params<B>) -> Self {
        Self {
            layers: spec
                .layers
                .iter()
                .map(|l| LayerState::initial(l, params))
                .collect(),
        }
    }

    /// One SGD step of every layer given dL/dtheta per layer.
    pub fn step(
        &self,
        spec: &MlpSpec,
        params: &Params<B>,
        grads: Vec<Tensor<B, 2>>,
        first_order: bool,
    ) -> Self {
        let layers = self
            .layers
            .iter()
            .zip(&spec.layers)
            .zip(grads)
            .map(|((state, l), g)| state.step(l, params, g, first_order))
            .collect();
        Self { layers }
    }

    /// Soft update `(1 - tau) self + tau other`, without gradient.
    pub fn mix(&self, other: &Self, tau: f64, spec: &MlpSpec) -> Self {
        let layers = self
            .layers
            .iter()
            .zip(&other.layers)
            .zip(&spec.layers)
            .map(|((a, b), l)| a.mix(b, tau, l))
            .collect();
        Self { layers }
    }

    /// The effective parameters without gradient.
    pub fn detach(&self) -> Vec<Tensor<B, 2>> {
        self.layers
            .iter()
            .map(|l| l.theta.clone().detach())
            .collect()
    }

    /// The effective parameters.
    pub fn thetas(&self) -> Vec<Tensor<B, 2>> {
        self.layers.iter().map(|l| l.theta.clone()).collect()
    }
}

/// What the backward pass needs from the forward pass.
#[derive(Clone, Debug)]
pub struct Trace<B: Backend> {
    /// Input of each layer with a trailing column of ones: `[T, N, d_in + 1]`.
    pub inputs: Vec<Tensor<B, 3>>,
    /// Pre-activation (output before ReLU) of each layer: `[T, N, d_out]`.
    pub pre: Vec<Tensor<B, 3>>,
}

impl<B: Backend> Trace<B> {
    /// Output of the last layer (no activation).
    pub fn output(&self) -> Tensor<B, 3> {
        self.pre.last().expect("at least one layer").clone()
    }
}

/// theta (`[T, P]`) as the matrix `[W*; b*]` (`[T, d_in + 1, d_out]`): theta stores W*
/// row-major followed by b*, which is exactly this matrix, so `[x, 1] [W*; b*] = x W* + b*`
/// is one matmul, and its gradient with respect to theta is one matmul too.
pub(crate) fn theta_matrix<B: Backend>(theta: &Tensor<B, 2>, spec: &LayerSpec) -> Tensor<B, 3> {
    let t = theta.dims()[0];
    theta.clone().reshape([t, spec.d_in + 1, spec.d_out])
}

/// Appends a column of ones: `[T, N, d]` -> `[T, N, d + 1]`.
pub(crate) fn with_ones<B: Backend>(x: Tensor<B, 3>) -> Tensor<B, 3> {
    let [t, n, _] = x.dims();
    let ones = Tensor::ones([t, n, 1], &x.device());
    Tensor::cat(vec![x, ones], 2)
}

/// `x [T, N, K] @ w [T or 1, K, M]`; a shared `w` multiplies all rows at once.
pub(crate) fn batched_matmul<B: Backend>(x: Tensor<B, 3>, w: Tensor<B, 3>) -> Tensor<B, 3> {
    let [t, n, k] = x.dims();
    if w.dims()[0] == 1 && t > 1 {
        let m = w.dims()[2];
        x.reshape([1, t * n, k]).matmul(w).reshape([t, n, m])
    } else {
        x.matmul(w)
    }
}

/// Forward pass of an MLP (ReLU between layers) for inputs `[T, N, d_in]` and thetas
/// `[T or 1, P]` per layer.
pub fn forward<B: Backend>(spec: &MlpSpec, thetas: &[Tensor<B, 2>], x: Tensor<B, 3>) -> Trace<B> {
    let n = spec.layers.len();
    let mut inputs = Vec::with_capacity(n);
    let mut pre = Vec::with_capacity(n);
    let mut h = with_ones(x);
    for (i, (layer, theta)) in spec.layers.iter().zip(thetas).enumerate() {
        let p = batched_matmul(h.clone(), theta_matrix(theta, layer));
        inputs.push(h.clone());
        if i + 1 < n {
            // relu([p, 1]) = [relu(p), 1]; appending before the ReLU keeps the ReLU's
            // backward on contiguous tensors.
            h = relu(with_ones(p.clone()));
        }
        pre.push(p);
    }
    Trace { inputs, pre }
}

/// Sets to zero the entries where `pre <= 0` (the derivative of ReLU).
pub fn relu_backward<B: Backend>(grad: Tensor<B, 3>, pre: &Tensor<B, 3>) -> Tensor<B, 3> {
    grad.mask_fill(pre.clone().lower_equal_elem(0.0), 0.0)
}

/// Backward pass of an MLP: given dL/d(output) (`[T, N, d_out]`), returns dL/dtheta of every
/// layer (`[T, P]`) and dL/d(input) (`[T, N, d_in]`). `extra` adds a gradient on the
/// pre-activation of one hidden layer (the advantage head reads it).
pub fn backward<B: Backend>(
    spec: &MlpSpec,
    thetas: &[Tensor<B, 2>],
    trace: &Trace<B>,
    d_out: Tensor<B, 3>,
    extra: Option<(usize, Tensor<B, 3>)>,
) -> (Vec<Tensor<B, 2>>, Tensor<B, 3>) {
    let n = spec.layers.len();
    let mut grads = vec![None; n];
    let mut d_pre = d_out;
    let mut d_in = None;
    for i in (0..n).rev() {
        let layer = &spec.layers[i];
        if let Some((j, g)) = &extra {
            if *j == i {
                d_pre = d_pre + g.clone();
            }
        }
        let t = d_pre.dims()[0];
        let d_theta = trace.inputs[i]
            .clone()
            .swap_dims(1, 2)
            .matmul(d_pre.clone());
        grads[i] = Some(d_theta.reshape([t, layer.theta_len()]));
        let w = theta_matrix(&thetas[i], layer).narrow(1, 0, layer.d_in);
        let d_h = batched_matmul(d_pre, w.swap_dims(1, 2));
        if i == 0 {
            d_in = Some(d_h);
            break;
        }
        d_pre = relu_backward(d_h, &trace.pre[i - 1]);
    }
    let grads = grads
        .into_iter()
        .map(|g| g.expect("every layer visited"))
        .collect();
    (grads, d_in.expect("first layer visited"))
}

/// The states of a policy: body and optional advantage head.
#[derive(Clone, Debug)]
pub struct PolicyState<B: Backend> {
    /// Body obs -> act (pre-tanh).
    pub body: MlpState<B>,
    /// Advantage head.
    pub head: Option<MlpState<B>>,
}

impl<B: Backend> PolicyState<B> {
    /// The meta-parameters' state.
    pub fn initial(layout: &ModelLayout, params: &Params<B>) -> Self {
        Self {
            body: MlpState::initial(&layout.policy, params),
            head: layout.head.as_ref().map(|h| MlpState::initial(h, params)),
        }
    }
}

/// Policy mean tanh(body(obs)) and the body's trace.
pub fn policy_mean<B: Backend>(
    layout: &ModelLayout,
    body: &[Tensor<B, 2>],
    obs: Tensor<B, 3>,
) -> (Tensor<B, 3>, Trace<B>) {
    let trace = forward(&layout.policy, body, obs);
    (trace.output().tanh(), trace)
}

/// Index of the body layer whose pre-activation feeds the advantage head (the last hidden).
pub(crate) fn head_source_layer(layout: &ModelLayout) -> usize {
    layout.policy.layers.len() - 2
}

/// Input of the advantage head before its ReLU: last hidden pre-activation ++ action.
pub(crate) fn head_input<B: Backend>(
    layout: &ModelLayout,
    trace: &Trace<B>,
    act: Tensor<B, 3>,
) -> Tensor<B, 3> {
    Tensor::cat(vec![trace.pre[head_source_layer(layout)].clone(), act], 2)
}

/// Value V(obs): `[T, N, 1]`.
pub fn value<B: Backend>(
    layout: &ModelLayout,
    thetas: &[Tensor<B, 2>],
    obs: Tensor<B, 3>,
) -> Tensor<B, 3> {
    forward(&layout.value, thetas, obs).output()
}
