//! PEARL's learner (Rakelly et al., 2019, as their code trains it), read top to bottom in
//! [`PearlLearner::step`]: the encoder infers z from each task's context, the twin Q
//! functions regress on `reward_scale r + gamma V'(s', z)` and the encoder learns from that
//! loss plus the KL term; the state-value function V regresses on `min Q - log pi` and the
//! tanh-Gaussian policy maximises `min Q - log pi`, both with z held fixed (no gradient into
//! the encoder); V's target copy follows by Polyak averaging. Entropy weight 1 with the
//! rewards scaled instead of a tuned temperature.

use burn::module::{AutodiffModule, Module};
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, GradientsParams, Optimizer};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::encoder::{ContextEncoder, ContextSpec};
use super::targets::{q_target, v_target};
use crate::data::DataError;
use crate::rl::agent::{normals, pack, unpack};
use crate::rl::nets::{self, tensor2, to_vec, Mlp};
use crate::rl::sac::{squashed_sample, Critics};

/// PEARL's hyperparameters; the defaults are the appendix's Table 3 (and PEARL's code where
/// the table is silent).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PearlConfig {
    /// Hidden layers of the policy, Q and V networks (3 x 300).
    pub hidden: Vec<usize>,
    /// Hidden layers of the context encoder (3 x 200).
    pub encoder_hidden: Vec<usize>,
    /// Size of the latent task variable z (5).
    pub z_dim: usize,
    /// Adam's learning rate for policy, Q, V and encoder (3e-4).
    pub lr: f64,
    /// Rewards are multiplied by this in the Q target (5); the entropy weight stays 1.
    pub reward_scale: f64,
    /// Weight of KL(posterior || N(0, I)), summed over the step's tasks (0.1).
    pub kl_weight: f64,
    /// Discount (0.99).
    pub gamma: f64,
    /// Polyak rate of V's target copy (0.005).
    pub tau: f64,
    /// Weight of the squared pre-tanh mean and of the squared log std in the policy loss
    /// (1e-3 each, as PEARL's code).
    pub policy_reg: f64,
    /// Tasks per gradient step (the meta-batch; Table 3: 4-10).
    pub tasks_per_step: usize,
    /// Context transitions per task (Table 3: 100-256; 256, the size of the evaluation's
    /// adaptation batch).
    pub context_size: usize,
    /// RL transitions per task and step (256).
    pub batch_size: usize,
    /// Whether the next observation is part of a context transition (PEARL's default: no).
    pub next_obs_in_context: bool,
    /// Weight of a behaviour-cloning term in the policy loss: `bc_weight` times the mean
    /// squared distance of the deterministic action from the data's ([`PearlStats::action_gap`]).
    /// 0, Offline PEARL as the paper runs it; positive only as a diagnostic ablation that
    /// keeps the policy near the actions the critics were trained on.
    #[serde(default)]
    pub bc_weight: f64,
}

impl Default for PearlConfig {
    fn default() -> Self {
        Self {
            hidden: vec![300, 300, 300],
            encoder_hidden: vec![200, 200, 200],
            z_dim: 5,
            lr: 3e-4,
            reward_scale: 5.0,
            kl_weight: 0.1,
            gamma: 0.99,
            tau: 0.005,
            policy_reg: 1e-3,
            tasks_per_step: 5,
            context_size: 256,
            batch_size: 256,
            next_obs_in_context: false,
            bc_weight: 0.0,
        }
    }
}

impl PearlConfig {
    /// Checks what would otherwise fail inside a step.
    pub fn validate(&self) -> Result<(), DataError> {
        let bad = |m: String| Err(DataError::Config(m));
        if self.z_dim == 0 {
            return bad("PEARL's latent size must be positive".into());
        }
        if self.tasks_per_step == 0 || self.context_size == 0 || self.batch_size == 0 {
            return bad("tasks per step, context size and batch size must be positive".into());
        }
        if self.hidden.contains(&0) || self.encoder_hidden.contains(&0) {
            return bad(format!(
                "PEARL's hidden layers must have positive widths, not {:?} / {:?}",
                self.hidden, self.encoder_hidden
            ));
        }
        if self.gamma > 1.0 || self.tau > 1.0 {
            return bad(format!(
                "PEARL's gamma ({}) and tau ({}) must be at most 1",
                self.gamma, self.tau
            ));
        }
        for (name, v) in [
            ("lr", self.lr),
            ("reward_scale", self.reward_scale),
            ("kl_weight", self.kl_weight),
            ("gamma", self.gamma),
            ("tau", self.tau),
            ("policy_reg", self.policy_reg),
            ("bc_weight", self.bc_weight),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(format!(
                    "PEARL's {name} must be a finite non-negative number, not {v}"
                ));
            }
        }
        {
            use crate::limits::{field, MAX_BATCH, MAX_WIDTH};
            let named = || -> Result<(), String> {
                field::widths("pearl.hidden", &self.hidden)?;
                field::widths("pearl.encoder_hidden", &self.encoder_hidden)?;
                field::count("pearl.z_dim", self.z_dim, MAX_WIDTH)?;
                field::lr("pearl.lr", self.lr)?;
                field::non_negative("pearl.reward_scale", self.reward_scale)?;
                field::non_negative("pearl.kl_weight", self.kl_weight)?;
                field::gamma("pearl.gamma", self.gamma)?;
                field::unit("pearl.tau", self.tau)?;
                field::non_negative("pearl.policy_reg", self.policy_reg)?;
                field::non_negative("pearl.bc_weight", self.bc_weight)?;
                field::count("pearl.tasks_per_step", self.tasks_per_step, 10_000)?;
                field::count("pearl.context_size", self.context_size, MAX_BATCH)?;
                field::count("pearl.batch_size", self.batch_size, MAX_BATCH)?;
                Ok(())
            };
            if let Err(m) = named() {
                return bad(m);
            }
        }
        Ok(())
    }
}

/// One gradient step's data: for each of `tasks` tasks, `context_len` context rows and
/// `batch_len` RL transitions, row-major and task after task.
#[derive(Clone, Debug, Default)]
pub struct PearlBatch {
    /// Tasks.
    pub tasks: usize,
    /// Context transitions per task.
    pub context_len: usize,
    /// `[tasks, context_len, context width]`.
    pub context: Vec<f32>,
    /// RL transitions per task.
    pub batch_len: usize,
    /// `[tasks * batch_len, obs]`.
    pub obs: Vec<f32>,
    /// `[tasks * batch_len, act]`.
    pub actions: Vec<f32>,
    /// `[tasks * batch_len]`.
    pub rewards: Vec<f32>,
    /// `[tasks * batch_len, obs]`.
    pub next_obs: Vec<f32>,
    /// `[tasks * batch_len]`: 1 where the episode terminated (no bootstrap).
    pub terminals: Vec<f32>,
}

impl PearlBatch {
    /// Whether the sizes fit each other and `spec` (an error that names them if not).
    pub fn check(&self, spec: &ContextSpec) -> Result<(), DataError> {
        let (t, n, c) = (self.tasks, self.batch_len, self.context_len);
        let (od, ad, w) = (spec.obs_dim, spec.act_dim, spec.width());
        let rows = t * n;
        let sizes_ok = t > 0
            && n > 0
            && c > 0
            && self.context.len() == t * c * w
            && self.obs.len() == rows * od
            && self.next_obs.len() == rows * od
            && self.actions.len() == rows * ad
            && self.rewards.len() == rows
            && self.terminals.len() == rows;
        if !sizes_ok {
            return Err(DataError::Config(format!(
                "a PEARL batch of {t} tasks x ({c} context rows of {w}, {n} transitions of obs {od} / action {ad}) has other sizes"
            )));
        }
        Ok(())
    }
}

/// Losses of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PearlStats {
    /// Sum of the two Q functions' mean squared errors.
    pub q_loss: f64,
    /// V's mean squared error.
    pub v_loss: f64,
    /// Policy loss `mean(log pi - min Q)` plus the regulariser.
    pub policy_loss: f64,
    /// KL(posterior || prior), mean over the step's tasks.
    pub kl: f64,
    /// Mean of min(Q1, Q2) at the data's actions (before this step's update).
    #[serde(default)]
    pub q_data: f64,
    /// Mean of min(Q1, Q2) at fresh actions of the policy (after the critics' update). Far
    /// above `q_data` on data whose actions are near the best, while the policy returns less
    /// than the data, it is the critics extrapolating to actions the data lack.
    #[serde(default)]
    pub q_policy: f64,
    /// Mean log-density of the policy's fresh actions.
    #[serde(default)]
    pub log_pi: f64,
    /// Mean squared distance, per action dimension, of the policy's deterministic action
    /// (the tanh of its mean, what the evaluation runs) from the data's action at the same
    /// state: how far the policy has moved from what the critics were trained on.
    #[serde(default)]
    pub action_gap: f64,
}

impl PearlStats {
    /// Whether every loss is finite.
    pub fn is_finite(&self) -> bool {
        [
            self.q_loss,
            self.v_loss,
            self.policy_loss,
            self.kl,
            self.q_data,
            self.q_policy,
            self.log_pi,
            self.action_gap,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

/// Encoder, policy, twin Q, V and V's target copy, with one Adam each.
pub struct PearlLearner<B: AutodiffBackend> {
    /// Hyperparameters.
    pub config: PearlConfig,
    /// Sizes of a context transition.
    pub spec: ContextSpec,
    device: B::Device,
    /// Context encoder.
    pub encoder: ContextEncoder<B>,
    /// Policy on `[obs, z]`, output `[mean, log std]` before the tanh.
    pub policy: Mlp<B>,
    /// Twin Q on `[obs, z, action]`.
    pub critics: Critics<B>,
    /// V on `[obs, z]`.
    pub value: Mlp<B>,
    /// V's target copy.
    pub target_value: Mlp<B::InnerBackend>,
    encoder_opt: OptimizerAdaptor<Adam, ContextEncoder<B>, B>,
    policy_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    critic_opt: OptimizerAdaptor<Adam, Critics<B>, B>,
    value_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    steps: u64,
}

/// The learner's networks on `device`, initialised from `rng` (encoder, policy, Q, V).
fn networks<B: Backend>(
    config: &PearlConfig,
    spec: ContextSpec,
    rng: &mut ChaCha8Rng,
    device: &B::Device,
) -> (ContextEncoder<B>, Mlp<B>, Critics<B>, Mlp<B>) {
    let (obs_z, act) = (spec.obs_dim + config.z_dim, spec.act_dim);
    let encoder = ContextEncoder::new(spec, &config.encoder_hidden, config.z_dim, rng, device);
    let policy = Mlp::new(&nets::widths(obs_z, &config.hidden, 2 * act), rng, device);
    let critics = Critics::new(obs_z, act, &config.hidden, rng, device);
    let value = Mlp::new(&nets::widths(obs_z, &config.hidden, 1), rng, device);
    (encoder, policy, critics, value)
}

impl<B: AutodiffBackend> PearlLearner<B> {
    /// A fresh learner for observations and actions of `spec`.
    pub fn new(
        config: PearlConfig,
        spec: ContextSpec,
        rng: &mut ChaCha8Rng,
        device: &B::Device,
    ) -> Result<Self, DataError> {
        config.validate()?;
        if spec.next_obs != config.next_obs_in_context {
            return Err(DataError::Config(format!(
                "the context spec says next observations {}, the configuration {}",
                spec.next_obs, config.next_obs_in_context
            )));
        }
        let (encoder, policy, critics, value) = networks::<B>(&config, spec, rng, device);
        let target_value = value.valid();
        Ok(Self {
            config,
            spec,
            device: device.clone(),
            encoder,
            policy,
            critics,
            value,
            target_value,
            encoder_opt: nets::adam().init(),
            policy_opt: nets::adam().init(),
            critic_opt: nets::adam().init(),
            value_opt: nets::adam().init(),
            steps: 0,
        })
    }

    /// Gradient steps done.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// z repeated for each of a task's `n` rows: `[T, z] -> [T n, z]`.
    fn per_row(z: Tensor<B, 2>, n: usize) -> Tensor<B, 2> {
        let [t, d] = z.dims();
        z.reshape([t, 1, d]).repeat_dim(1, n).reshape([t * n, d])
    }

    /// One gradient step of every network on `b`; `rng` draws z and the policy's actions.
    pub fn step(&mut self, b: &PearlBatch, rng: &mut ChaCha8Rng) -> Result<PearlStats, DataError> {
        b.check(&self.spec)?;
        let (t, n, c) = (b.tasks, b.batch_len, b.context_len);
        let (od, ad, zd, w) = (
            self.spec.obs_dim,
            self.spec.act_dim,
            self.config.z_dim,
            self.spec.width(),
        );
        let rows = t * n;
        let dev = &self.device;
        let cfg = &self.config;

        // Task inference: the posterior of each task from its context, z drawn from it.
        let context = Tensor::<B, 3>::from_data(TensorData::new(b.context.clone(), [t, c, w]), dev);
        let posterior = self.encoder.posterior(context);
        let kl = posterior.kl_to_standard_normal().sum();
        let z = posterior.sample(tensor2::<B>(normals(t * zd, 1.0, rng), zd, dev));
        let z_rows = Self::per_row(z, n);
        let z_fixed = z_rows.clone().detach();

        // Q functions and encoder: the Bellman error plus the KL term.
        let obs = tensor2::<B>(b.obs.clone(), od, dev);
        let actions = tensor2::<B>(b.actions.clone(), ad, dev);
        let next_obs_z = Tensor::cat(
            vec![
                tensor2::<B::InnerBackend>(b.next_obs.clone(), od, dev),
                z_fixed.clone().inner(),
            ],
            1,
        );
        let y = q_target(
            tensor2::<B>(b.rewards.clone(), 1, dev),
            tensor2::<B>(b.terminals.clone(), 1, dev),
            Tensor::from_inner(self.target_value.forward(next_obs_z)),
            cfg.reward_scale,
            cfg.gamma,
        );
        let actions_data = actions.clone().detach();
        let (q1, q2) = self
            .critics
            .forward(Tensor::cat(vec![obs.clone(), z_rows], 1), actions);
        let q_data = q1.clone().min_pair(q2.clone()).detach().mean();
        let q_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        let mut grads = (q_loss.clone() + kl.clone().mul_scalar(cfg.kl_weight)).backward();
        let critic_grads = GradientsParams::from_module(&mut grads, &self.critics);
        let encoder_grads = GradientsParams::from_module(&mut grads, &self.encoder);
        self.critics = self
            .critic_opt
            .step(cfg.lr, self.critics.clone(), critic_grads);
        self.encoder = self
            .encoder_opt
            .step(cfg.lr, self.encoder.clone(), encoder_grads);

        // V and the policy, with z fixed: a fresh reparameterised action a ~ pi(.|s, z).
        let obs_z = Tensor::cat(vec![obs, z_fixed], 1);
        let out = self.policy.forward(obs_z.clone());
        let mean = out.clone().narrow(1, 0, ad);
        let log_std = out.clone().narrow(1, ad, ad).clamp(-20.0, 2.0);
        let gap = (mean.clone().tanh() - actions_data).square().mean();
        let action_gap = gap.clone().detach();
        let eps = tensor2::<B>(normals(rows * ad, 1.0, rng), ad, dev);
        let (a_new, log_pi) = squashed_sample(out, eps, ad);
        // The critics only pass gradients on to the action here: without their own weight
        // gradients (they were stepped above), the backward pass is a third cheaper.
        let (q1_new, q2_new) = self.critics.clone().no_grad().forward(obs_z.clone(), a_new);
        let v = self.value.forward(obs_z);
        let v_loss = (v - v_target(q1_new.clone(), q2_new.clone(), log_pi.clone()))
            .square()
            .mean();
        let regulariser =
            (mean.square().mean() + log_std.square().mean()).mul_scalar(cfg.policy_reg);
        let q_new = q1_new.min_pair(q2_new);
        let (q_policy, log_pi_mean) = (
            q_new.clone().detach().mean(),
            log_pi.clone().detach().mean(),
        );
        let mut policy_loss = (log_pi - q_new).mean() + regulariser;
        if cfg.bc_weight > 0.0 {
            policy_loss = policy_loss + gap.mul_scalar(cfg.bc_weight);
        }
        let mut grads = (v_loss.clone() + policy_loss.clone()).backward();
        let value_grads = GradientsParams::from_module(&mut grads, &self.value);
        let policy_grads = GradientsParams::from_module(&mut grads, &self.policy);
        self.value = self.value_opt.step(cfg.lr, self.value.clone(), value_grads);
        self.policy = self
            .policy_opt
            .step(cfg.lr, self.policy.clone(), policy_grads);

        self.target_value = self
            .target_value
            .clone()
            .polyak(&self.value.valid(), cfg.tau);
        self.steps += 1;
        let scalar = |x: Tensor<B, 1>| f64::from(to_vec(x)[0]);
        Ok(PearlStats {
            q_loss: scalar(q_loss),
            v_loss: scalar(v_loss),
            policy_loss: scalar(policy_loss),
            kl: scalar(kl) / t as f64,
            q_data: scalar(q_data),
            q_policy: scalar(q_policy),
            log_pi: scalar(log_pi_mean),
            action_gap: scalar(action_gap),
        })
    }

    /// The whole state: networks, V's target, the four Adam states and the step count.
    pub fn save(&self) -> Result<Vec<u8>, DataError> {
        let header = serde_json::to_vec(&Header {
            config: self.config.clone(),
            spec: self.spec,
            steps: self.steps,
        })
        .map_err(|e| DataError::Checkpoint(e.to_string()))?;
        let sections = [
            header,
            nets::module_bytes(&self.encoder)?,
            nets::module_bytes(&self.policy)?,
            nets::module_bytes(&self.critics)?,
            nets::module_bytes(&self.value)?,
            nets::module_bytes(&self.target_value)?,
            nets::record_bytes::<B, _>(self.encoder_opt.to_record())?,
            nets::record_bytes::<B, _>(self.policy_opt.to_record())?,
            nets::record_bytes::<B, _>(self.critic_opt.to_record())?,
            nets::record_bytes::<B, _>(self.value_opt.to_record())?,
        ];
        let refs: Vec<&[u8]> = sections.iter().map(Vec::as_slice).collect();
        Ok(pack(&refs))
    }

    /// A learner restored from [`PearlLearner::save`]'s bytes, or from a checkpoint file's
    /// (those bytes sealed with their checksum, which is checked).
    pub fn load(bytes: &[u8], device: &B::Device) -> Result<Self, DataError> {
        let bytes = match crate::data::durable::unseal(bytes) {
            Ok(Some(payload)) => payload,
            Ok(None) => bytes,
            Err(e) => {
                return Err(DataError::Checkpoint(format!(
                    "a corrupt PEARL checkpoint: {e}"
                )))
            }
        };
        let s = unpack(bytes)
            .map_err(|_| DataError::Checkpoint("a truncated or corrupt PEARL checkpoint".into()))?;
        if s.len() != 10 {
            return Err(DataError::Checkpoint(format!(
                "a PEARL checkpoint has 10 sections, this one {}",
                s.len()
            )));
        }
        let h: Header = serde_json::from_slice(s[0])
            .map_err(|e| DataError::Checkpoint(format!("PEARL checkpoint header: {e}")))?;
        let mut rng = rand::SeedableRng::seed_from_u64(0);
        let mut l = Self::new(h.config, h.spec, &mut rng, device)?;
        l.encoder = nets::load_module(l.encoder, s[1], device)?;
        l.policy = nets::load_module(l.policy, s[2], device)?;
        l.critics = nets::load_module(l.critics, s[3], device)?;
        l.value = nets::load_module(l.value, s[4], device)?;
        l.target_value = nets::load_module(l.target_value, s[5], device)?;
        l.encoder_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[6], device)?);
        l.policy_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[7], device)?);
        l.critic_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[8], device)?);
        l.value_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[9], device)?);
        l.steps = h.steps;
        Ok(l)
    }

    /// The parts that act: encoder and policy, in host memory.
    pub fn agent(&self) -> Result<super::agent::PearlAgent, DataError> {
        super::agent::PearlAgent::new(
            self.config.z_dim,
            self.spec,
            &self.encoder.valid(),
            &self.policy.valid(),
        )
    }
}

/// What a checkpoint says about itself.
#[derive(Serialize, Deserialize)]
struct Header {
    config: PearlConfig,
    spec: ContextSpec,
    steps: u64,
}
