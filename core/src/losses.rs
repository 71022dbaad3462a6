//! The MACAW losses, each with its derivative with respect to the network output (the inner
//! loop uses the derivatives; the outer loop lets autodiff differentiate the losses), and the
//! two outer losses made of them, `value_outer_loss` and `policy_outer_loss`, which
//! [`crate::meta`] calls. Every loss is returned per task (`[T]`): a mean over the task's
//! batch. A new term of an outer loss is a function here added in one of the two; autodiff
//! differentiates it.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::batch::TaskBatch;
use crate::config::{LossConfig, PolicyLoss};
use crate::layout::ModelLayout;
use crate::nets::{policy_mean, MlpState};

fn per_task<B: Backend>(x: Tensor<B, 3>) -> Tensor<B, 1> {
    let t = x.dims()[0];
    x.sum_dim(2).mean_dim(1).reshape([t])
}

/// Mean squared error of predictions `[T, N, 1]` against targets `[T, N, 1]`.
pub fn mse<B: Backend>(pred: Tensor<B, 3>, target: Tensor<B, 3>) -> Tensor<B, 1> {
    per_task((pred - target).powi_scalar(2))
}

/// The value function's outer loss per task: the mean squared error of its outer predictions
/// `v` (`[T, N, 1]`) against their bootstrapped target `target` (no gradient). `_cfg` holds
/// the coefficients of any further term.
pub(crate) fn value_outer_loss<B: Backend>(
    v: Tensor<B, 3>,
    target: Tensor<B, 3>,
    _cfg: &LossConfig,
) -> Tensor<B, 1> {
    mse(v, target)
}

/// The policy's outer loss per task: the AWR loss of the adapted policy body `body` on the
/// outer batch, weighted by the AWR weights of the batch's advantages `adv` (no gradient).
pub(crate) fn policy_outer_loss<B: Backend>(
    layout: &ModelLayout,
    body: &MlpState<B>,
    outer: &TaskBatch<B>,
    adv: Tensor<B, 3>,
    cfg: &LossConfig,
) -> Tensor<B, 1> {
    let weights = awr_weights(adv, cfg);
    let (mean, _) = policy_mean(layout, &body.thetas(), outer.obs.clone());
    awr(mean, outer.actions.clone(), weights, cfg)
}

/// d mse / d pred.
pub fn mse_grad<B: Backend>(pred: Tensor<B, 3>, target: Tensor<B, 3>) -> Tensor<B, 3> {
    let n = pred.dims()[1] as f64;
    (pred - target).mul_scalar(2.0 / n)
}

/// AWR weights exp(min((A - mean A) / (std A + eps) / T, ln max_weight)) with the batch mean
/// and unbiased standard deviation of each task; no gradient. All ones for the
/// maximum-likelihood policy loss.
pub(crate) fn awr_weights<B: Backend>(adv: Tensor<B, 3>, cfg: &LossConfig) -> Tensor<B, 3> {
    let adv = adv.detach();
    if cfg.policy_loss == PolicyLoss::MaximumLikelihood {
        return adv.ones_like();
    }
    let n = adv.dims()[1];
    let mean = adv.clone().mean_dim(1);
    let centred = adv - mean;
    let var = centred
        .clone()
        .powi_scalar(2)
        .sum_dim(1)
        .div_scalar((n.max(2) - 1) as f64);
    let std = var.sqrt().add_scalar(cfg.awr_std_eps);
    (centred / std)
        .div_scalar(cfg.awr_temperature)
        .clamp_max(cfg.awr_max_weight.ln())
        .exp()
}

/// AWR loss: mean over the batch of -w * sum_dims log N(a | mean, std^2).
pub(crate) fn awr<B: Backend>(
    mean: Tensor<B, 3>,
    act: Tensor<B, 3>,
    weights: Tensor<B, 3>,
    cfg: &LossConfig,
) -> Tensor<B, 1> {
    let k = act.dims()[2] as f64;
    let var = cfg.policy_std * cfg.policy_std;
    let log_norm = k * (cfg.policy_std.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln());
    let sq = (act - mean).powi_scalar(2).sum_dim(2).div_scalar(2.0 * var);
    let log_prob = sq.neg().sub_scalar(log_norm);
    per_task(log_prob.neg() * weights)
}

/// d awr / d mean.
pub fn awr_grad<B: Backend>(
    mean: Tensor<B, 3>,
    act: Tensor<B, 3>,
    weights: Tensor<B, 3>,
    cfg: &LossConfig,
) -> Tensor<B, 3> {
    let n = mean.dims()[1] as f64;
    let var = cfg.policy_std * cfg.policy_std;
    (mean - act).mul(weights).div_scalar(n * var)
}

/// Advantage-regression coefficient softplus(c): `[1, 1]` (the stable
/// [`crate::layers::softplus`]).
pub fn adv_coef<B: Backend>(raw: Tensor<B, 2>) -> Tensor<B, 2> {
    crate::layers::softplus(raw)
}

/// Advantage regression softplus(c) * mean (head - A)^2, with raw (unnormalised) advantages.
pub(crate) fn adv_regression<B: Backend>(
    head: Tensor<B, 3>,
    adv: Tensor<B, 3>,
    coef: Tensor<B, 2>,
) -> Tensor<B, 1> {
    mse(head, adv) * coef.reshape([1])
}

/// d adv_regression / d head.
pub fn adv_regression_grad<B: Backend>(
    head: Tensor<B, 3>,
    adv: Tensor<B, 3>,
    coef: Tensor<B, 2>,
) -> Tensor<B, 3> {
    mse_grad(head, adv) * coef.unsqueeze::<3>()
}
