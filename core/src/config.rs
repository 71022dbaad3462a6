//! Every number of the method in one serde struct. `Default` is the standard configuration of
//! the authors' code (`standard.json`, see `macaw-facts.md`); nothing else in the crate hides a
//! constant of the algorithm.

use serde::{Deserialize, Serialize};

pub use crate::layer_kind::LayerKind;

/// Which meta-gradient the outer step computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MetaGradient {
    /// Exact gradients through the inner step (the paper's method).
    SecondOrder,
    /// The inner gradients are treated as constants (first-order MAML).
    FirstOrder,
}

/// Network shapes shared by the policy and the value function.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetConfig {
    /// Hidden widths of the policy body and of the value function.
    pub hidden: Vec<usize>,
    /// Hidden widths of the policy's advantage head (input: last hidden pre-activation ++ action).
    pub head_hidden: Vec<usize>,
    /// Whether the policy has the advantage head (and the inner loss its regression term).
    pub advantage_head: bool,
    /// Layer type of every layer.
    pub layer_kind: LayerKind,
    /// Latent size c of the weight-transform layers.
    pub latent_dim: usize,
    /// W^wt and b^wt are drawn from U(-init_range, init_range).
    pub wt_init_range: f64,
    /// z is drawn from N(0, (z_init_scale / d_out)^2).
    pub z_init_scale: f64,
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            hidden: vec![100, 100, 100],
            head_hidden: vec![32],
            advantage_head: true,
            layer_kind: LayerKind::WeightTransform,
            latent_dim: 100,
            wt_init_range: 0.1,
            z_init_scale: 1.0,
        }
    }
}

/// The losses of the inner and the outer loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// Discount of the Monte-Carlo returns and of the bootstrapped value target.
    pub gamma: f64,
    /// Fixed standard deviation of the Gaussian policy.
    pub policy_std: f64,
    /// AWR temperature T.
    pub awr_temperature: f64,
    /// AWR weights are clipped at this value (the reference clips the exponent at log 20).
    pub awr_max_weight: f64,
    /// Added to the batch standard deviation of the advantages before dividing (the reference
    /// has none; without it a batch of equal advantages divides by zero).
    pub awr_std_eps: f64,
    /// Initial value of the advantage-regression coefficient softplus(c) (c = ln of this).
    pub adv_coef_init: f64,
    /// Soft update of the target value function after the inner step:
    /// target = (1 - tau) target + tau adapted.
    pub target_tau: f64,
    /// Policy loss of both loops: advantage-weighted (MACAW) or plain maximum likelihood
    /// (the meta-behaviour-cloning baseline; use it without the advantage head).
    pub policy_loss: PolicyLoss,
}

/// The policy loss of both loops.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyLoss {
    /// AWR: log-likelihood weighted by exponentiated normalised advantages.
    AdvantageWeighted,
    /// Unweighted log-likelihood (behaviour cloning).
    MaximumLikelihood,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            policy_std: 0.2,
            awr_temperature: 1.0,
            awr_max_weight: 20.0,
            awr_std_eps: 1e-6,
            adv_coef_init: 0.01,
            target_tau: 0.1,
            policy_loss: PolicyLoss::AdvantageWeighted,
        }
    }
}

/// The inner loop (adaptation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InnerConfig {
    /// Number of SGD steps of the value function, then of the policy.
    pub steps: usize,
    /// Initial value of every learned step size softplus(raw) (raw = ln of this).
    pub step_size_init: f64,
    /// Whether the step sizes are meta-learned (otherwise they stay at their initial value).
    pub learn_step_sizes: bool,
    /// Transitions in one adaptation batch.
    pub batch_size: usize,
    /// Initial value of the value function's step sizes, if not `step_size_init`
    /// (Meta-World: 1e-4).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value_step_size_init: Option<f64>,
    /// Initial value of the policy's step sizes, if not `step_size_init` (Meta-World: 1e-2).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_step_size_init: Option<f64>,
}

impl InnerConfig {
    /// The initial step sizes of the value function and of the policy.
    pub fn step_size_inits(&self) -> (f64, f64) {
        (
            self.value_step_size_init.unwrap_or(self.step_size_init),
            self.policy_step_size_init.unwrap_or(self.step_size_init),
        )
    }
}

impl Default for InnerConfig {
    fn default() -> Self {
        Self {
            steps: 1,
            step_size_init: 1e-3,
            learn_step_sizes: true,
            batch_size: 256,
            value_step_size_init: None,
            policy_step_size_init: None,
        }
    }
}

/// Adam's constants (PyTorch's defaults, which the reference uses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// The outer loop (meta-training).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OuterConfig {
    /// Tasks per meta-step (drawn without replacement).
    pub tasks_per_step: usize,
    /// Transitions in one outer batch.
    pub batch_size: usize,
    /// Adam learning rate of the value function's parameters.
    pub value_lr: f64,
    /// Adam learning rate of the policy's parameters (advantage head included).
    pub policy_lr: f64,
    /// Adam learning rate of the learned step sizes and the advantage coefficient.
    pub adaptation_lr: f64,
    /// Exact second-order or first-order meta-gradient.
    pub meta_gradient: MetaGradient,
    /// Adam's constants.
    pub adam: AdamConfig,
}

impl Default for OuterConfig {
    fn default() -> Self {
        Self {
            tasks_per_step: 5,
            batch_size: 256,
            value_lr: 1e-5,
            policy_lr: 1e-4,
            adaptation_lr: 1e-3,
            meta_gradient: MetaGradient::SecondOrder,
            adam: AdamConfig::default(),
        }
    }
}

/// The whole MACAW configuration. `MacawConfig::default()` is the standard configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MacawConfig {
    /// Network shapes.
    pub net: NetConfig,
    /// Loss constants.
    pub loss: LossConfig,
    /// Inner loop.
    pub inner: InnerConfig,
    /// Outer loop.
    pub outer: OuterConfig,
}

impl MacawConfig {
    /// The meta-behaviour-cloning baseline: the same meta-learner with maximum-likelihood
    /// policy losses in both loops and no advantage head.
    pub fn meta_bc() -> Self {
        let mut c = Self::default();
        c.loss.policy_loss = PolicyLoss::MaximumLikelihood;
        c.net.advantage_head = false;
        c
    }

    /// The multi-task baseline's networks and learning rates (the paper's Table 4): plain
    /// 3 x 100 MLPs (no weight transform, no advantage head), Adam with value and policy
    /// learning rates 1e-4, 5 tasks of 256 transitions per step.
    pub fn multitask() -> Self {
        let mut c = Self::default();
        c.net.layer_kind = LayerKind::Plain;
        c.net.advantage_head = false;
        c.outer.value_lr = 1e-4;
        c.outer.policy_lr = 1e-4;
        c
    }

    /// Checks every number of the configuration against its documented range (see the
    /// limits in this module: [`MAX_WIDTH`], [`MAX_HIDDEN_LAYERS`], [`MAX_INNER_STEPS`],
    /// [`MAX_BATCH_SIZE`], [`MAX_TASKS_PER_STEP`]) and the combinations that cannot work.
    /// The error names the field and its value.
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        self.net.validate()?;
        self.loss.validate()?;
        self.inner.validate()?;
        self.outer.validate()?;
        if self.loss.policy_loss == PolicyLoss::MaximumLikelihood && self.net.advantage_head {
            return Err(config_error(
                "loss.policy_loss = maximum_likelihood has no advantages to regress: set net.advantage_head = false",
            ));
        }
        Ok(())
    }
}

/// Largest hidden width of any layer and largest latent size c.
pub const MAX_WIDTH: usize = 65_536;
/// Most hidden layers of one network (policy body, value function or advantage head).
pub const MAX_HIDDEN_LAYERS: usize = 64;
/// Most inner SGD steps of one adaptation (the paper takes 1).
pub const MAX_INNER_STEPS: usize = 100;
/// Most transitions of one inner or outer batch (the paper's are 256).
pub const MAX_BATCH_SIZE: usize = 1 << 20;
/// Most tasks of one meta-step (the paper's are 5 and 10).
pub const MAX_TASKS_PER_STEP: usize = 1024;

fn config_error(what: impl Into<String>) -> crate::error::MacawError {
    crate::error::MacawError::Config(what.into())
}

/// `v` finite and positive, and a positive normal number as `f32` (the tensors' type).
fn check_positive(name: &str, v: f64) -> Result<(), crate::error::MacawError> {
    if v.is_finite() && v > 0.0 && (v as f32).is_normal() {
        Ok(())
    } else {
        Err(config_error(format!(
            "{name} must be positive and finite (as f32), got {v}"
        )))
    }
}

/// `v` finite, at least 0, and finite as `f32`.
fn check_non_negative(name: &str, v: f64) -> Result<(), crate::error::MacawError> {
    if v >= 0.0 && (v as f32).is_finite() {
        Ok(())
    } else {
        Err(config_error(format!(
            "{name} must be non-negative and finite (as f32), got {v}"
        )))
    }
}

/// `v` in `[lo, hi]` when `hi_inclusive`, else in `[lo, hi)` (NaN is never in range).
fn check_unit(
    name: &str,
    v: f64,
    lo: f64,
    hi: f64,
    hi_inclusive: bool,
) -> Result<(), crate::error::MacawError> {
    let ok = v >= lo && (v < hi || (hi_inclusive && v == hi));
    if ok {
        Ok(())
    } else {
        let close = if hi_inclusive { ']' } else { ')' };
        Err(config_error(format!(
            "{name} must be in [{lo}, {hi}{close}, got {v}"
        )))
    }
}

/// `v` in `1..=max`.
pub(crate) fn check_count(
    name: &str,
    v: usize,
    max: usize,
) -> Result<(), crate::error::MacawError> {
    if (1..=max).contains(&v) {
        Ok(())
    } else {
        Err(config_error(format!(
            "{name} must be between 1 and {max}, got {v}"
        )))
    }
}

/// A list of hidden widths: at most [`MAX_HIDDEN_LAYERS`] of them, each in `1..=MAX_WIDTH`.
fn check_widths(name: &str, widths: &[usize]) -> Result<(), crate::error::MacawError> {
    if widths.len() > MAX_HIDDEN_LAYERS {
        return Err(config_error(format!(
            "{name} has {} hidden layers, at most {MAX_HIDDEN_LAYERS} are allowed",
            widths.len()
        )));
    }
    for (i, &w) in widths.iter().enumerate() {
        check_count(&format!("{name}[{i}]"), w, MAX_WIDTH)?;
    }
    Ok(())
}

impl NetConfig {
    /// Checks the shapes and initialisation constants (see [`MacawConfig::validate`]).
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        if self.hidden.is_empty() {
            return Err(config_error(
                "net.hidden must name at least one hidden layer",
            ));
        }
        check_widths("net.hidden", &self.hidden)?;
        check_widths("net.head_hidden", &self.head_hidden)?;
        self.layer_kind.validate(self)?;
        check_positive("net.wt_init_range", self.wt_init_range)?;
        check_non_negative("net.z_init_scale", self.z_init_scale)
    }
}

impl LossConfig {
    /// Checks the loss constants (see [`MacawConfig::validate`]).
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(config_error(format!(
                "loss.gamma must be in (0, 1], got {}",
                self.gamma
            )));
        }
        check_positive("loss.policy_std", self.policy_std)?;
        check_positive("loss.awr_temperature", self.awr_temperature)?;
        check_positive("loss.awr_max_weight", self.awr_max_weight)?;
        check_non_negative("loss.awr_std_eps", self.awr_std_eps)?;
        check_positive("loss.adv_coef_init", self.adv_coef_init)?;
        check_unit("loss.target_tau", self.target_tau, 0.0, 1.0, true)
    }
}

impl InnerConfig {
    /// Checks the inner loop's numbers (see [`MacawConfig::validate`]).
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        check_count("inner.steps", self.steps, MAX_INNER_STEPS)?;
        check_count("inner.batch_size", self.batch_size, MAX_BATCH_SIZE)?;
        check_positive("inner.step_size_init", self.step_size_init)?;
        if let Some(v) = self.value_step_size_init {
            check_positive("inner.value_step_size_init", v)?;
        }
        if let Some(v) = self.policy_step_size_init {
            check_positive("inner.policy_step_size_init", v)?;
        }
        Ok(())
    }
}

impl AdamConfig {
    /// Checks Adam's constants: `beta1` and `beta2` in [0, 1), `eps` positive and finite.
    /// `prefix` names the struct in errors (e.g. `outer.adam`).
    pub fn validate(&self, prefix: &str) -> Result<(), crate::error::MacawError> {
        check_unit(&format!("{prefix}.beta1"), self.beta1, 0.0, 1.0, false)?;
        check_unit(&format!("{prefix}.beta2"), self.beta2, 0.0, 1.0, false)?;
        check_positive(&format!("{prefix}.eps"), self.eps)
    }
}

impl OuterConfig {
    /// Checks the outer loop's numbers (see [`MacawConfig::validate`]).
    pub fn validate(&self) -> Result<(), crate::error::MacawError> {
        check_count(
            "outer.tasks_per_step",
            self.tasks_per_step,
            MAX_TASKS_PER_STEP,
        )?;
        check_count("outer.batch_size", self.batch_size, MAX_BATCH_SIZE)?;
        check_positive("outer.value_lr", self.value_lr)?;
        check_positive("outer.policy_lr", self.policy_lr)?;
        check_positive("outer.adaptation_lr", self.adaptation_lr)?;
        self.adam.validate("outer.adam")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each case breaks one number of the standard configuration; validation must reject it
    /// with an error that names the field (so each case fails without its own check).
    #[test]
    fn every_number_is_checked_with_a_named_error() {
        type Edit = fn(&mut MacawConfig);
        let cases: Vec<(&str, Edit)> = vec![
            ("net.hidden must name", |c| c.net.hidden.clear()),
            ("net.hidden[1]", |c| c.net.hidden[1] = 0),
            ("net.hidden[0]", |c| c.net.hidden[0] = MAX_WIDTH + 1),
            ("net.hidden has 65", |c| c.net.hidden = vec![4; 65]),
            ("net.head_hidden[0]", |c| c.net.head_hidden[0] = 0),
            ("net.head_hidden[0]", |c| c.net.head_hidden[0] = usize::MAX),
            ("net.head_hidden has 65", |c| {
                c.net.head_hidden = vec![4; 65]
            }),
            ("net.latent_dim", |c| c.net.latent_dim = 0),
            ("net.latent_dim", |c| c.net.latent_dim = MAX_WIDTH + 1),
            ("net.latent_dim", |c| {
                c.net.layer_kind = LayerKind::Plain;
                c.net.latent_dim = 1 << 40;
            }),
            ("net.wt_init_range", |c| c.net.wt_init_range = 0.0),
            ("net.wt_init_range", |c| c.net.wt_init_range = -0.1),
            ("net.wt_init_range", |c| c.net.wt_init_range = f64::NAN),
            ("net.wt_init_range", |c| c.net.wt_init_range = f64::INFINITY),
            ("net.wt_init_range", |c| c.net.wt_init_range = 1e300),
            ("net.z_init_scale", |c| c.net.z_init_scale = -1.0),
            ("net.z_init_scale", |c| c.net.z_init_scale = f64::NAN),
            ("net.z_init_scale", |c| c.net.z_init_scale = f64::INFINITY),
            ("loss.gamma", |c| c.loss.gamma = 0.0),
            ("loss.gamma", |c| c.loss.gamma = 1.5),
            ("loss.gamma", |c| c.loss.gamma = f64::NAN),
            ("loss.policy_std", |c| c.loss.policy_std = 0.0),
            ("loss.policy_std", |c| c.loss.policy_std = f64::INFINITY),
            ("loss.awr_temperature", |c| c.loss.awr_temperature = -1.0),
            ("loss.awr_temperature", |c| {
                c.loss.awr_temperature = f64::NAN
            }),
            ("loss.awr_max_weight", |c| c.loss.awr_max_weight = 0.0),
            ("loss.awr_max_weight", |c| {
                c.loss.awr_max_weight = f64::INFINITY
            }),
            ("loss.awr_std_eps", |c| c.loss.awr_std_eps = -1e-6),
            ("loss.awr_std_eps", |c| c.loss.awr_std_eps = f64::NAN),
            ("loss.awr_std_eps", |c| c.loss.awr_std_eps = f64::INFINITY),
            ("loss.adv_coef_init", |c| c.loss.adv_coef_init = 0.0),
            ("loss.adv_coef_init", |c| c.loss.adv_coef_init = f64::NAN),
            ("loss.adv_coef_init", |c| c.loss.adv_coef_init = 1e-300),
            ("loss.target_tau", |c| c.loss.target_tau = -0.1),
            ("loss.target_tau", |c| c.loss.target_tau = 1.1),
            ("loss.target_tau", |c| c.loss.target_tau = f64::NAN),
            ("inner.steps", |c| c.inner.steps = 0),
            ("inner.steps", |c| c.inner.steps = 100_000),
            ("inner.batch_size", |c| c.inner.batch_size = 0),
            ("inner.batch_size", |c| {
                c.inner.batch_size = MAX_BATCH_SIZE + 1
            }),
            ("inner.step_size_init", |c| c.inner.step_size_init = 0.0),
            ("inner.step_size_init", |c| {
                c.inner.step_size_init = f64::NAN
            }),
            ("inner.value_step_size_init", |c| {
                c.inner.value_step_size_init = Some(-1.0)
            }),
            ("inner.value_step_size_init", |c| {
                c.inner.value_step_size_init = Some(f64::INFINITY)
            }),
            ("inner.policy_step_size_init", |c| {
                c.inner.policy_step_size_init = Some(0.0)
            }),
            ("inner.policy_step_size_init", |c| {
                c.inner.policy_step_size_init = Some(f64::NAN)
            }),
            ("outer.tasks_per_step", |c| c.outer.tasks_per_step = 0),
            ("outer.tasks_per_step", |c| {
                c.outer.tasks_per_step = MAX_TASKS_PER_STEP + 1
            }),
            ("outer.batch_size", |c| c.outer.batch_size = 0),
            ("outer.batch_size", |c| c.outer.batch_size = usize::MAX),
            ("outer.value_lr", |c| c.outer.value_lr = 0.0),
            ("outer.value_lr", |c| c.outer.value_lr = f64::NAN),
            ("outer.policy_lr", |c| c.outer.policy_lr = -1e-4),
            ("outer.policy_lr", |c| c.outer.policy_lr = f64::INFINITY),
            ("outer.adaptation_lr", |c| c.outer.adaptation_lr = 0.0),
            ("outer.adaptation_lr", |c| c.outer.adaptation_lr = f64::NAN),
            ("outer.adam.beta1", |c| c.outer.adam.beta1 = 1.0),
            ("outer.adam.beta1", |c| c.outer.adam.beta1 = -0.1),
            ("outer.adam.beta1", |c| c.outer.adam.beta1 = f64::NAN),
            ("outer.adam.beta2", |c| c.outer.adam.beta2 = 1.0),
            ("outer.adam.beta2", |c| c.outer.adam.beta2 = 2.0),
            ("outer.adam.beta2", |c| c.outer.adam.beta2 = f64::NAN),
            ("outer.adam.eps", |c| c.outer.adam.eps = 0.0),
            ("outer.adam.eps", |c| c.outer.adam.eps = -1e-8),
            ("outer.adam.eps", |c| c.outer.adam.eps = f64::INFINITY),
            ("outer.adam.eps", |c| c.outer.adam.eps = f64::NAN),
            ("maximum_likelihood", |c| {
                c.loss.policy_loss = PolicyLoss::MaximumLikelihood
            }),
        ];
        for (i, (needle, edit)) in cases.iter().enumerate() {
            let mut c = MacawConfig::default();
            edit(&mut c);
            match c.validate() {
                Ok(()) => panic!("case {i} ({needle}) was accepted: {c:?}"),
                Err(e) => {
                    assert!(
                        matches!(e, crate::error::MacawError::Config(_)),
                        "case {i}: {e}"
                    );
                    assert!(
                        e.to_string().contains(needle),
                        "case {i}: {e} lacks {needle:?}"
                    );
                }
            }
        }
    }

    /// The standard configuration, the baselines' and the edges of every range are accepted.
    #[test]
    fn standard_configurations_and_range_edges_are_accepted() {
        for c in [
            MacawConfig::default(),
            MacawConfig::meta_bc(),
            MacawConfig::multitask(),
        ] {
            c.validate().unwrap();
        }
        let mut c = MacawConfig::default();
        c.net.hidden = vec![MAX_WIDTH; 2];
        c.net.latent_dim = MAX_WIDTH;
        c.net.z_init_scale = 0.0;
        c.loss.gamma = 1.0;
        c.loss.awr_std_eps = 0.0;
        c.loss.target_tau = 0.0;
        c.inner.steps = MAX_INNER_STEPS;
        c.inner.batch_size = MAX_BATCH_SIZE;
        c.outer.batch_size = MAX_BATCH_SIZE;
        c.outer.tasks_per_step = MAX_TASKS_PER_STEP;
        c.outer.adam.beta1 = 0.0;
        c.outer.adam.beta2 = 0.0;
        c.validate().unwrap();
        c.loss.target_tau = 1.0;
        c.net.layer_kind = LayerKind::Plain;
        c.net.latent_dim = 0;
        c.net.head_hidden.clear();
        c.validate().unwrap();
    }
}
