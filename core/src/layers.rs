//! Weight-transform and plain layers: their effective parameters theta = (W*, b*) and one SGD
//! step on them, for several tasks at once.
//!
//! A weight-transform layer has z (`[1, c]`), W^wt (`[P, c]`) and b^wt (`[1, P]`), and
//! theta = z W^wt^T + b^wt (`[1, P]`); the first d_in*d_out entries of theta, row-major, are W*
//! (`d_in x d_out`), the rest b*, and y = x W* + b*. Given g = dL/dtheta of an inner loss,
//! dL/dz = g W^wt, dL/dW^wt = g^T z, dL/db^wt = g. The step never builds the `P x c` update of
//! W^wt: an adapted layer keeps W^wt plus a list of rank-one corrections (one per step), so
//! W_eff = W^wt - sum_i a_i g_i^T z_i, and every product with W_eff is a product with W^wt plus
//! a few dot products. This is the same function, so gradients through it are the same.
//!
//! The leading dimension of every state tensor is the task: `1` for the shared meta-parameters
//! (broadcast over tasks) and `T` once adapted.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::config::LayerKind;
use crate::layout::LayerSpec;
use crate::params::Params;

/// One rank-one correction `-coef * g^T z` of W^wt (per task).
#[derive(Clone, Debug)]
struct Correction<B: Backend> {
    /// `[T, P]`.
    g: Tensor<B, 2>,
    /// `[T or 1, c]`.
    z: Tensor<B, 2>,
    /// `[1, 1]`.
    coef: Tensor<B, 2>,
}

/// `W z_t` for every row z_t of `z` (`[T, c]` -> `[T, P]`), computed as `(W z^T)^T` so that
/// the gradient with respect to W is produced contiguous, like the one of `g W` (a transposed
/// W-sized gradient would make their accumulation take a slow strided path).
fn w_times_rows<B: Backend>(w: &Tensor<B, 2>, z: &Tensor<B, 2>) -> Tensor<B, 2> {
    w.clone().matmul(z.clone().transpose()).transpose()
}

/// Row-wise dot product of `[T, n]` tensors (broadcasting a leading 1): `[T, 1]`.
fn row_dot<B: Backend>(a: Tensor<B, 2>, b: Tensor<B, 2>) -> Tensor<B, 2> {
    (a * b).sum_dim(1)
}

/// The state of one layer during adaptation, for every task of a batch.
#[derive(Clone, Debug)]
pub struct LayerState<B: Backend> {
    /// Effective parameters (W* flattened row-major, then b*): `[T or 1, P]`.
    pub theta: Tensor<B, 2>,
    /// What the layer's kind keeps besides theta.
    kind: KindState<B>,
}

/// A layer's state besides theta, by kind.
#[derive(Clone, Debug)]
enum KindState<B: Backend> {
    /// A plain layer: its effective parameters are all there is.
    Plain,
    /// A weight-transform layer.
    WeightTransform(WtState<B>),
}

/// The state of a weight-transform layer besides theta.
#[derive(Clone, Debug)]
struct WtState<B: Backend> {
    /// z: `[T or 1, c]`.
    z: Tensor<B, 2>,
    /// b^wt: `[T or 1, P]`.
    b: Tensor<B, 2>,
    /// W^wt z with the meta-parameters' W^wt: `[T or 1, P]`. Linear in z, so the soft update
    /// of a target network mixes it without a pass over W^wt.
    wz: Tensor<B, 2>,
    /// The rank-one corrections of W^wt, one per step taken.
    corrections: Vec<Correction<B>>,
}

impl<B: Backend> WtState<B> {
    /// W_eff^T applied to each row of `g` (`[T, P]` -> `[T, c]`).
    fn w_eff_t_times(&self, w: &Tensor<B, 2>, g: Tensor<B, 2>) -> Tensor<B, 2> {
        let mut m = g.clone().matmul(w.clone());
        for c in &self.corrections {
            m = m - c.z.clone() * row_dot(c.g.clone(), g.clone()) * c.coef.clone();
        }
        m
    }
}

/// softplus(x) = ln(1 + e^x), written so that it keeps f32's relative precision: for
/// x <= 0 `ln_1p(e^x)`, for x > 0 `x + ln_1p(e^-x)`, the value of the host engine's
/// `host::kernels::Real::softplus`. burn's `activation::softplus` computes `ln(e^x + 1)`,
/// which at a trained model's raw step sizes (about -10.7, a step of 2.3e-5) is off by about
/// 2e-3 relative because `e^x + 1` rounds. The two branches are selected by a mask rather
/// than summed (`max(x, 0) + ln_1p(e^-|x|)` is the same value, but its gradient subtracts
/// 0.5 from 0.5 and loses sigmoid(x) below about -15); each branch sees only its own
/// inputs (the others set to 0), so neither overflows nor passes a NaN gradient.
pub fn softplus<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    let positive = x.clone().greater_elem(0.0);
    let xn = x.clone().mask_fill(positive.clone(), 0.0);
    let xp = x.mask_fill(positive.clone().bool_not(), 0.0);
    let below = xn.exp().log1p();
    let above = xp.clone() + xp.neg().exp().log1p();
    below.mask_where(positive, above)
}

/// Step sizes softplus(raw) of a layer, each `[1, 1]`: (z, W, b) or (W, b).
fn step_sizes<B: Backend>(spec: &LayerSpec, params: &Params<B>) -> Vec<Tensor<B, 2>> {
    let raw = softplus(params.tensors[spec.step].clone());
    let n = raw.dims()[1];
    (0..n).map(|i| raw.clone().narrow(1, i, 1)).collect()
}

impl<B: Backend> LayerState<B> {
    /// The state of a plain layer.
    fn plain(theta: Tensor<B, 2>) -> Self {
        Self {
            theta,
            kind: KindState::Plain,
        }
    }

    /// The state of a weight-transform layer.
    fn weight_transform(theta: Tensor<B, 2>, state: WtState<B>) -> Self {
        Self {
            theta,
            kind: KindState::WeightTransform(state),
        }
    }

    /// The state of the meta-parameters (task dimension 1).
    pub fn initial(spec: &LayerSpec, params: &Params<B>) -> Self {
        let w = params.tensors[spec.w].clone();
        let b = params.tensors[spec.b].clone();
        match spec.kind {
            LayerKind::WeightTransform => {
                let z = params.tensors[spec.z.expect("weight-transform layer has z")].clone();
                let wz = w_times_rows(&w, &z);
                let theta = wz.clone() + b.clone();
                let corrections = Vec::new();
                Self::weight_transform(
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
                let theta = Tensor::cat(vec![w.reshape([1, spec.d_in * spec.d_out]), b], 1);
                Self::plain(theta)
            }
        }
    }

    /// theta = W_eff z + b for these raw parameters, given `wz` = W^wt z.
    fn assemble(
        wz: &Tensor<B, 2>,
        z: &Tensor<B, 2>,
        b: &Tensor<B, 2>,
        corrections: &[Correction<B>],
    ) -> Tensor<B, 2> {
        let mut theta = wz.clone() + b.clone();
        for c in corrections {
            theta = theta - c.g.clone() * (row_dot(c.z.clone(), z.clone()) * c.coef.clone());
        }
        theta
    }

    /// One SGD step with the layer's learned step sizes, given `g = dL/dtheta` (`[T, P]`).
    /// With `first_order`, the inner gradients (of theta and of the raw parameters) are
    /// treated as constants.
    pub fn step(
        &self,
        spec: &LayerSpec,
        params: &Params<B>,
        g: Tensor<B, 2>,
        first_order: bool,
    ) -> Self {
        let g = if first_order { g.detach() } else { g };
        let steps = step_sizes(spec, params);
        match &self.kind {
            KindState::WeightTransform(state) => {
                let w = &params.tensors[spec.w];
                let (z, b) = (state.z.clone(), state.b.clone());
                let (a_z, a_w, a_b) = (steps[0].clone(), steps[1].clone(), steps[2].clone());
                let mut dz = state.w_eff_t_times(w, g.clone());
                let mut z_old = z.clone();
                if first_order {
                    dz = dz.detach();
                    z_old = z_old.detach();
                }
                let z_new = z - dz * a_z;
                let b_new = b - g.clone() * a_b;
                let mut corrections = state.corrections.clone();
                corrections.push(Correction {
                    g,
                    z: z_old,
                    coef: a_w,
                });
                let wz = w_times_rows(w, &z_new);
                let theta = Self::assemble(&wz, &z_new, &b_new, &corrections);
                let (z, b) = (z_new, b_new);
                Self::weight_transform(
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
                let g_w = g.clone().narrow(1, 0, nw) * steps[0].clone();
                let g_b = g.narrow(1, nw, spec.d_out) * steps[1].clone();
                let theta = self.theta.clone() - Tensor::cat(vec![g_w, g_b], 1);
                Self::plain(theta)
            }
        }
    }

    /// `(1 - tau) self + tau other` in raw parameters, without gradient (the soft update of a
    /// target network; `other` is an adaptation of `self`'s meta-parameters).
    pub fn mix(&self, other: &Self, tau: f64, spec: &LayerSpec) -> Self {
        let lerp = |a: &Tensor<B, 2>, b: &Tensor<B, 2>| {
            a.clone().detach().mul_scalar(1.0 - tau) + b.clone().detach().mul_scalar(tau)
        };
        match (&self.kind, &other.kind) {
            (KindState::WeightTransform(this), KindState::WeightTransform(other)) => {
                let z = lerp(&this.z, &other.z);
                let wz = lerp(&this.wz, &other.wz);
                let b = lerp(&this.b, &other.b);
                let scaled = |cs: &[Correction<B>], s: f64| {
                    cs.iter()
                        .map(|c| Correction {
                            g: c.g.clone().detach(),
                            z: c.z.clone().detach(),
                            coef: c.coef.clone().detach().mul_scalar(s),
                        })
                        .collect::<Vec<_>>()
                };
                let mut corrections = scaled(&this.corrections, 1.0 - tau);
                corrections.extend(scaled(&other.corrections, tau));
                let theta = Self::assemble(&wz, &z, &b, &corrections);
                Self::weight_transform(
                    theta,
                    WtState {
                        z,
                        b,
                        wz,
                        corrections,
                    },
                )
            }
            (KindState::Plain, KindState::Plain) => Self::plain(lerp(&self.theta, &other.theta)),
            _ => panic!(
                "the two states differ in kind (the layout: {:?})",
                spec.kind
            ),
        }
    }

    /// The adapted raw parameters in file shapes, one row per task: z `[T, c]`, W^wt
    /// `[T, P, c]` (materialised) and b^wt `[T, P]`; or W `[T, d_in, d_out]` and b `[T, d_out]`.
    /// Used by the conformance output, never on a hot path.
    pub fn raw(
        &self,
        spec: &LayerSpec,
        params: &Params<B>,
        tasks: usize,
    ) -> Vec<(&'static str, Tensor<B, 3>)> {
        match &self.kind {
            KindState::WeightTransform(state) => {
                let w = params.tensors[spec.w].clone();
                let [p, c] = w.dims();
                let mut w_eff: Tensor<B, 3> = w.unsqueeze::<3>().repeat_dim(0, tasks);
                for corr in &state.corrections {
                    let g = corr.g.clone().reshape([tasks, p, 1]);
                    let z = corr.z.clone().expand([tasks, c]).reshape([tasks, 1, c]);
                    w_eff = w_eff - g.matmul(z) * corr.coef.clone().unsqueeze::<3>();
                }
                let z = state.z.clone().expand([tasks, c]);
                let b = state.b.clone().expand([tasks, p]);
                vec![
                    ("z", z.unsqueeze_dim(1)),
                    ("w", w_eff),
                    ("b", b.unsqueeze_dim(1)),
                ]
            }
            KindState::Plain => {
                let nw = spec.d_in * spec.d_out;
                let theta = self.theta.clone().expand([tasks, nw + spec.d_out]);
                let w = theta
                    .clone()
                    .narrow(1, 0, nw)
                    .reshape([tasks, spec.d_in, spec.d_out]);
                let b = theta.narrow(1, nw, spec.d_out).unsqueeze_dim(1);
                vec![("w", w), ("b", b)]
            }
        }
    }
}

/// W* (`[T, d_in, d_out]`) and b* (`[T, 1, d_out]`) of a theta (`[T, P]`).
pub fn split_theta<B: Backend>(
    theta: &Tensor<B, 2>,
    spec: &LayerSpec,
) -> (Tensor<B, 3>, Tensor<B, 3>) {
    let t = theta.dims()[0];
    let nw = spec.d_in * spec.d_out;
    let w = theta
        .clone()
        .narrow(1, 0, nw)
        .reshape([t, spec.d_in, spec.d_out]);
    let b = theta
        .clone()
        .narrow(1, nw, spec.d_out)
        .reshape([t, 1, spec.d_out]);
    (w, b)
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Tensor, TensorData};

    use crate::backend::CpuAutodiff;

    /// softplus in f64.
    fn softplus_f64(x: f64) -> f64 {
        x.max(0.0) + (-x.abs()).exp().ln_1p()
    }

    fn sigmoid_f64(x: f64) -> f64 {
        if x >= 0.0 {
            1.0 / (1.0 + (-x).exp())
        } else {
            x.exp() / (1.0 + x.exp())
        }
    }

    /// The stable softplus and its autodiff gradient agree with f64 to f32 precision at the
    /// raw step sizes of trained models (-10 .. -20), at 0 and at positive values; burn's
    /// `ln(e^x + 1)` does not (which is why the stable one exists).
    #[test]
    fn stable_softplus_and_its_gradient_match_f64() {
        let xs: Vec<f32> = vec![
            -40.0, -20.0, -15.0, -12.0, -10.7, -10.0, -3.0, -0.5, 0.0, 0.5, 3.0, 10.0, 20.0, 40.0,
        ];
        let n = xs.len();
        let device = Default::default();
        let x = Tensor::<CpuAutodiff, 2>::from_data(TensorData::new(xs.clone(), [1, n]), &device)
            .require_grad();
        let y = super::softplus(x.clone());
        let grads = y.clone().sum().backward();
        let values: Vec<f32> = y.inner().into_data().into_vec().unwrap();
        let slopes: Vec<f32> = x.grad(&grads).unwrap().into_data().into_vec().unwrap();
        let rel = |got: f32, want: f64| ((got as f64 - want) / want).abs();
        for (i, &xi) in xs.iter().enumerate() {
            let (v, g) = (softplus_f64(xi as f64), sigmoid_f64(xi as f64));
            assert!(
                rel(values[i], v) < 1e-6,
                "softplus({xi}) = {} vs {v}",
                values[i]
            );
            assert!(
                rel(slopes[i], g) < 1e-6,
                "softplus'({xi}) = {} vs {g}",
                slopes[i]
            );
        }
        // burn's own softplus loses about 1e-3 relative at -10.7 (and more further out).
        let naive: Vec<f32> = burn::tensor::activation::softplus(x.inner(), 1.0)
            .into_data()
            .into_vec()
            .unwrap();
        assert!(rel(naive[4], softplus_f64(-10.7f32 as f64)) > 1e-4);
    }
}
