//! Every number of the method in one serde struct. `Default` is the standard configuration of
//! the authors' code (`standard.json`, see `macaw-facts.md`); nothing else in the crate hides a
//! constant of the algorithm.

use serde::{Deserialize, Serialize};

/// How a layer turns its parameters into a weight matrix and a bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayerKind {
    /// theta = W^wt z + b^wt, reshaped into W* and b* (the paper's appendix B).
    WeightTransform,
    /// An ordinary fully connected layer (the ablation without weight transform).
    Plain,
}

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

    /// Checks the values that would otherwise fail deep inside a computation.
    pub fn validate(&self) -> Result<(), crate::MacawError> {
        let bad = |what: &str| Err(crate::MacawError::Config(what.to_string()));
        if self.net.hidden.is_empty() {
            return bad("net.hidden must name at least one hidden layer");
        }
        if self
            .net
            .hidden
            .iter()
            .chain(&self.net.head_hidden)
            .any(|&w| w == 0)
        {
            return bad("every hidden width must be positive");
        }
        if self.net.layer_kind == LayerKind::WeightTransform && self.net.latent_dim == 0 {
            return bad("net.latent_dim must be positive for weight-transform layers");
        }
        if !(self.loss.gamma > 0.0 && self.loss.gamma <= 1.0) {
            return bad("loss.gamma must be in (0, 1]");
        }
        for (name, v) in [
            ("loss.policy_std", self.loss.policy_std),
            ("loss.awr_temperature", self.loss.awr_temperature),
            ("loss.awr_max_weight", self.loss.awr_max_weight),
            ("loss.adv_coef_init", self.loss.adv_coef_init),
            ("inner.step_size_init", self.inner.step_size_init),
            ("inner.value_step_size_init", self.inner.step_size_inits().0),
            (
                "inner.policy_step_size_init",
                self.inner.step_size_inits().1,
            ),
            ("outer.value_lr", self.outer.value_lr),
            ("outer.policy_lr", self.outer.policy_lr),
            ("outer.adaptation_lr", self.outer.adaptation_lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{name} must be positive and finite, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.loss.target_tau) {
            return bad("loss.target_tau must be in [0, 1]");
        }
        if self.inner.steps == 0 || self.inner.batch_size == 0 || self.outer.batch_size == 0 {
            return bad("inner.steps, inner.batch_size and outer.batch_size must be positive");
        }
        if self.loss.policy_loss == PolicyLoss::MaximumLikelihood && self.net.advantage_head {
            return bad("loss.policy_loss = maximum_likelihood has no advantages to regress: set net.advantage_head = false");
        }
        if self.outer.tasks_per_step == 0 {
            return bad("outer.tasks_per_step must be positive");
        }
        Ok(())
    }
}
