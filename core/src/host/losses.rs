//! The MACAW losses on the host engine, per task, with their derivatives with respect to the
//! network output (for the inner loop), the AWR weights of the advantages, the advantage
//! head's coefficient, the bootstrapped return the outer value loss is scored against, and
//! the two outer losses made of them (`Graph::value_outer_loss`, `Graph::policy_outer_loss`),
//! which `host/meta.rs` calls. The twin of [`crate::losses`]. A new term of an outer loss is
//! a method here added in one of the two; built from tape operations, it needs no backward
//! code.

use super::batch::BatchVars;
use super::graph::Graph;
use super::kernels::Real;
use super::layers::Mlp;
use super::tape::Var;
use crate::config::{LossConfig, PolicyLoss};

impl<'a, R: Real> Graph<'a, R> {
    /// Mean squared error per task `[T, 1, 1]`.
    pub fn mse(&mut self, pred: Var, target: Var) -> Var {
        let d = self.tape.sub(pred, target);
        let s = self.tape.square(d);
        self.tape.task_mean(s)
    }

    /// The value function's outer loss per task `[T, 1, 1]`: the mean squared error of its
    /// outer predictions `v` against their bootstrapped target `target` (constant), as
    /// [`crate::losses::value_outer_loss`].
    pub(super) fn value_outer_loss(&mut self, v: Var, target: Var) -> Var {
        self.mse(v, target)
    }

    /// The policy's outer loss per task `[T, 1, 1]`: the AWR loss of the adapted policy body
    /// `body` on the outer batch, weighted by the AWR weights of the batch's advantages `adv`
    /// (constant), as [`crate::losses::policy_outer_loss`].
    pub(super) fn policy_outer_loss(&mut self, body: &Mlp, outer: &BatchVars, adv: Var) -> Var {
        let weights = self.awr_weights(adv);
        let thetas = self.thetas(body, false);
        let (mean, _) = self.policy_mean(&thetas, outer.obs);
        self.awr(mean, outer.actions, weights)
    }

    pub(super) fn mse_grad(&mut self, pred: Var, target: Var) -> Var {
        let n = self.tape.shape(pred)[1] as f64;
        let d = self.tape.sub(pred, target);
        self.tape.scale(d, 2.0 / n)
    }

    /// AWR loss per task `[T, 1, 1]` with constant weights `[T, N, 1]`.
    pub(crate) fn awr(&mut self, mean: Var, act: Var, weights: Var) -> Var {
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

    pub(super) fn awr_grad(&mut self, mean: Var, act: Var, weights: Var) -> Var {
        let cfg = &self.config.loss;
        let n = self.tape.shape(mean)[1] as f64;
        let var = cfg.policy_std * cfg.policy_std;
        let d = self.tape.sub(mean, act);
        let dw = self.tape.mul(d, weights);
        self.tape.scale(dw, 1.0 / (n * var))
    }

    /// The advantage head's coefficient softplus(raw) (`[1, 1, 1]`), as
    /// [`crate::losses::adv_coef`].
    pub(super) fn adv_coef(&mut self, raw: usize) -> Var {
        let raw = self.param(raw);
        self.tape.softplus(raw)
    }

    /// AWR weights of advantages `[T, N, 1]` (constant).
    pub(crate) fn awr_weights(&mut self, adv: Var) -> Var {
        let shape = self.tape.shape(adv);
        let w = awr_weights(self.tape.value(adv), shape[0], shape[1], &self.config.loss);
        self.tape.constant(shape, w)
    }

    /// R + terminal_discount V(terminal_obs) with the given value thetas: `[T, N, 1]`.
    pub fn bootstrapped_return(&mut self, value: &[Var], batch: &BatchVars) -> Var {
        let v_term = self.value(value, batch.terminal_obs);
        let dv = self.tape.mul(batch.terminal_discount, v_term);
        self.tape.add(batch.mc_return, dv)
    }
}

/// AWR weights exp(min((A - mean) / (std + eps) / T, ln max)) per task (all ones for the
/// maximum-likelihood loss), as [`crate::losses::awr_weights`].
pub(crate) fn awr_weights<R: Real>(adv: &[R], tasks: usize, n: usize, cfg: &LossConfig) -> Vec<R> {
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
