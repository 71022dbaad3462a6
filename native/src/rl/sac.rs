//! Soft Actor-Critic (Haarnoja et al. 2018, "SAC: Algorithms and Applications", the version
//! with automatic entropy tuning), read top to bottom in [`Sac::update`].
//!
//! Defaults ([`SacConfig::default`]): actor and two critics 2 x 256 ReLU MLPs, Adam 3e-4
//! (beta 0.9 / 0.999, eps 1e-8) for actor, critics and log alpha, gamma 0.99, Polyak
//! tau 0.005 for the target critics (every update), minibatch 256, tanh-squashed Gaussian
//! policy with log std clamped to [-20, 2], initial alpha 1, target entropy -act_dim.
//! The critics' loss is the sum of both MSEs (as SpinningUp).

use burn::module::AutodiffModule;
use burn::module::Module;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, GradientsParams, Optimizer};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::agent::{normals, pack, unpack, Agent, Minibatch, UpdateStats};
use super::nets::{self, tensor2, to_vec, Mlp};
use super::RlError;

/// SAC's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden layer widths of the actor and of each critic (1 to 64 layers).
    pub hidden: Vec<usize>,
    /// Adam learning rate of the actor, the critics and log alpha, in (0, 1].
    pub lr: f64,
    /// Discount factor, in (0, 1].
    pub gamma: f64,
    /// Polyak rate of the target critics, applied after every update, in [0, 1].
    pub tau: f64,
    /// Entropy coefficient alpha before any update (> 0).
    pub init_alpha: f64,
    /// `None`: -act_dim.
    pub target_entropy: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            init_alpha: 1.0,
            target_entropy: None,
        }
    }
}

impl SacConfig {
    /// Checks every number; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::limits::field;
        field::widths("sac.hidden", &self.hidden)?;
        field::lr("sac.lr", self.lr)?;
        field::gamma("sac.gamma", self.gamma)?;
        field::unit("sac.tau", self.tau)?;
        if !(self.init_alpha.is_finite() && self.init_alpha > 0.0) {
            return Err(format!(
                "sac.init_alpha must be finite and positive, got {}",
                self.init_alpha
            ));
        }
        if let Some(t) = self.target_entropy.filter(|t| !t.is_finite()) {
            return Err(format!("sac.target_entropy must be finite, got {t}"));
        }
        Ok(())
    }
}

/// Twin Q networks on `[obs, act]`.
#[derive(Module, Debug)]
pub struct Critics<B: Backend> {
    /// First Q network, `[obs, act] -> 1`.
    pub q1: Mlp<B>,
    /// Second Q network, same shape; the targets use the smaller of the two.
    pub q2: Mlp<B>,
}

impl<B: Backend> Critics<B> {
    /// Both networks on `obs_dim + act_dim` inputs with the hidden widths `hidden`, initialised
    /// from `rng`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        device: &B::Device,
    ) -> Self {
        let widths = nets::widths(obs_dim + act_dim, hidden, 1);
        Self {
            q1: Mlp::new(&widths, rng, device),
            q2: Mlp::new(&widths, rng, device),
        }
    }

    /// Q values of both networks for a batch of `[n, obs_dim]` observations and `[n, act_dim]`
    /// actions, each `[n, 1]`.
    pub fn forward(&self, obs: Tensor<B, 2>, act: Tensor<B, 2>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let x = Tensor::cat(vec![obs, act], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }

    /// Both networks moved towards `source` by `tau` (see [`Mlp::polyak`]).
    pub fn polyak(self, source: &Critics<B>, tau: f64) -> Self {
        Self {
            q1: self.q1.polyak(&source.q1, tau),
            q2: self.q2.polyak(&source.q2, tau),
        }
    }
}

/// Tanh-squashed Gaussian: from the actor's raw output `[n, 2 act]` and standard normal
/// noise `[n, act]`, the action tanh(mu + sigma eps) and its log-density (with the
/// change-of-variables term 2 (log 2 - u - softplus(-2u)), the stable form of
/// log(1 - tanh(u)^2)).
pub fn squashed_sample<B: Backend>(
    out: Tensor<B, 2>,
    eps: Tensor<B, 2>,
    act_dim: usize,
) -> (Tensor<B, 2>, Tensor<B, 2>) {
    let mean = out.clone().narrow(1, 0, act_dim);
    let log_std = out.narrow(1, act_dim, act_dim).clamp(-20.0, 2.0);
    let u = mean + log_std.clone().exp() * eps.clone();
    let gauss = (eps.square().mul_scalar(-0.5) - log_std)
        .sum_dim(1)
        .sub_scalar(0.5 * (2.0 * std::f64::consts::PI).ln() * act_dim as f64);
    let squash = (u.clone().neg().add_scalar(std::f64::consts::LN_2)
        - nets::softplus(u.clone().mul_scalar(-2.0)))
    .mul_scalar(2.0)
    .sum_dim(1);
    (u.tanh(), gauss - squash)
}

/// A SAC agent: actor, twin critics with target copies, and the learned entropy coefficient.
pub struct Sac<B: AutodiffBackend> {
    /// The hyperparameters it was built with.
    pub config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    device: B::Device,
    /// Policy network, `obs -> [mean, log std]` (`2 act_dim` outputs) of the pre-tanh Gaussian.
    pub actor: Mlp<B>,
    /// The online critics.
    pub critics: Critics<B>,
    /// The target critics (no gradient), Polyak-averaged towards the online ones.
    pub target: Critics<B::InnerBackend>,
    actor_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    critic_opt: OptimizerAdaptor<Adam, Critics<B>, B>,
    /// log alpha and its Adam state (a scalar: host side, core's Adam).
    log_alpha: f32,
    alpha_opt: macaw_core::optim::Adam,
    updates: u64,
}

impl<B: AutodiffBackend> Sac<B> {
    /// A fresh agent with networks initialised from `rng` and alpha at `config.init_alpha`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        config: SacConfig,
        rng: &mut ChaCha8Rng,
        device: &B::Device,
    ) -> Self {
        let widths = nets::widths(obs_dim, &config.hidden, 2 * act_dim);
        let actor = Mlp::new(&widths, rng, device);
        let critics = Critics::new(obs_dim, act_dim, &config.hidden, rng, device);
        let target = critics.valid();
        let alpha_opt = macaw_core::optim::Adam::new(&[1], vec![config.lr], Default::default());
        Self {
            log_alpha: config.init_alpha.ln() as f32,
            config,
            obs_dim,
            act_dim,
            device: device.clone(),
            actor,
            critics,
            target,
            actor_opt: nets::adam().init(),
            critic_opt: nets::adam().init(),
            alpha_opt,
            updates: 0,
        }
    }

    /// The current entropy coefficient alpha (`exp(log alpha)`).
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    fn target_entropy(&self) -> f64 {
        self.config.target_entropy.unwrap_or(-(self.act_dim as f64))
    }
}

impl<B: AutodiffBackend> Agent for Sac<B> {
    fn act(&self, obs: &[f32], explore: bool, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let actor = self.actor.valid();
        let out = actor.forward(tensor2(obs.to_vec(), self.obs_dim, &self.device));
        if explore {
            let eps = tensor2(normals(self.act_dim, 1.0, rng), self.act_dim, &self.device);
            to_vec(squashed_sample(out, eps, self.act_dim).0)
        } else {
            to_vec(out.narrow(1, 0, self.act_dim).tanh())
        }
    }

    fn update(&mut self, b: &Minibatch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let (n, od, ad, dev) = (b.len, self.obs_dim, self.act_dim, &self.device);
        let alpha = self.alpha();
        let gamma = self.config.gamma;

        // Critic target: y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s')),
        // a' ~ pi(.|s'), without gradient.
        let next_obs = tensor2::<B::InnerBackend>(b.next_obs.clone(), od, dev);
        let eps_next = tensor2::<B::InnerBackend>(normals(n * ad, 1.0, rng), ad, dev);
        let (a_next, logp_next) =
            squashed_sample(self.actor.valid().forward(next_obs.clone()), eps_next, ad);
        let (tq1, tq2) = self.target.forward(next_obs, a_next);
        let soft_q = tq1.min_pair(tq2) - logp_next.mul_scalar(alpha);
        let rewards = tensor2::<B::InnerBackend>(b.rewards.clone(), 1, dev);
        let not_done = tensor2::<B::InnerBackend>(b.terminals.clone(), 1, dev)
            .neg()
            .add_scalar(1.0);
        let y = Tensor::<B, 2>::from_inner(rewards + not_done * soft_q.mul_scalar(gamma));

        // Critic step: sum of the two MSEs.
        let obs = tensor2::<B>(b.obs.clone(), od, dev);
        let actions = tensor2::<B>(b.actions.clone(), ad, dev);
        let (q1, q2) = self.critics.forward(obs.clone(), actions);
        let critic_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        let critic_loss_value = to_vec(critic_loss.clone())[0];
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        self.critics = self
            .critic_opt
            .step(self.config.lr, self.critics.clone(), grads);

        // Actor step: minimise alpha log pi(a|s) - min_i Q_i(s, a), a = reparameterised sample.
        let eps = tensor2::<B>(normals(n * ad, 1.0, rng), ad, dev);
        let (a_new, logp) = squashed_sample(self.actor.forward(obs.clone()), eps, ad);
        let (q1, q2) = self.critics.forward(obs, a_new);
        let actor_loss = (logp.clone().mul_scalar(alpha) - q1.min_pair(q2)).mean();
        let actor_loss_value = to_vec(actor_loss.clone())[0];
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self
            .actor_opt
            .step(self.config.lr, self.actor.clone(), grads);

        // Entropy coefficient: loss -log_alpha (log pi + target entropy), gradient
        // -(mean log pi + target entropy).
        let mean_logp = to_vec(logp.inner().mean())[0] as f64;
        let grad = -(mean_logp + self.target_entropy()) as f32;
        let mut p = [vec![self.log_alpha]];
        self.alpha_opt.update(&mut p, &[vec![grad]]);
        self.log_alpha = p[0][0];

        // Target critics.
        let online = self.critics.valid();
        self.target = self.target.clone().polyak(&online, self.config.tau);
        self.updates += 1;
        UpdateStats {
            critic_loss: critic_loss_value,
            actor_loss: Some(actor_loss_value),
            alpha,
        }
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn save(&self) -> Result<Vec<u8>, RlError> {
        let scalars = serde_json::to_vec(&SacScalars {
            updates: self.updates,
            log_alpha: self.log_alpha,
            alpha_step: self.alpha_opt.step,
            alpha_m: self.alpha_opt.m[0][0],
            alpha_v: self.alpha_opt.v[0][0],
        })
        .map_err(|e| RlError::Checkpoint(e.to_string()))?;
        let actor = nets::module_bytes(&self.actor)?;
        let critics = nets::module_bytes(&self.critics)?;
        let target = nets::module_bytes(&self.target)?;
        let aopt = nets::record_bytes::<B, _>(self.actor_opt.to_record())?;
        let copt = nets::record_bytes::<B, _>(self.critic_opt.to_record())?;
        Ok(pack(&[&scalars, &actor, &critics, &target, &aopt, &copt]))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RlError> {
        let s = unpack(bytes)?;
        if s.len() != 6 {
            return Err(RlError::Checkpoint(format!(
                "SAC state has {} sections, expected 6 (a TD3 checkpoint?)",
                s.len()
            )));
        }
        let sc: SacScalars =
            serde_json::from_slice(s[0]).map_err(|e| RlError::Checkpoint(e.to_string()))?;
        let dev = self.device.clone();
        self.actor = nets::load_module(self.actor.clone(), s[1], &dev)?;
        self.critics = nets::load_module(self.critics.clone(), s[2], &dev)?;
        self.target = nets::load_module(self.target.clone(), s[3], &dev)?;
        self.actor_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[4], &dev)?);
        self.critic_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[5], &dev)?);
        self.updates = sc.updates;
        self.log_alpha = sc.log_alpha;
        self.alpha_opt.step = sc.alpha_step;
        self.alpha_opt.m[0][0] = sc.alpha_m;
        self.alpha_opt.v[0][0] = sc.alpha_v;
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
struct SacScalars {
    updates: u64,
    log_alpha: f32,
    alpha_step: u64,
    alpha_m: f32,
    alpha_v: f32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;
    use macaw_core::Cpu;

    #[test]
    fn squashed_log_density_is_the_direct_computation() {
        // Two samples, two action dimensions; raw output [mean, log std] per row, one log std
        // beyond the clamp at 2.
        let out = [0.3, -1.2, -0.5, 0.1, -2.0, 0.7, 3.0, -1.5];
        let eps = [0.4, -1.1, 1.7, 0.2];
        let dev = Default::default();
        let t = |v: &[f64], cols: usize| {
            let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            Tensor::<Cpu, 2>::from_data(TensorData::new(v, [2, cols]), &dev)
        };
        let (a, logp) = squashed_sample(t(&out, 4), t(&eps, 2), 2);
        let (a, logp) = (to_vec(a), to_vec(logp));
        for i in 0..2 {
            let mut want = 0.0f64;
            for j in 0..2 {
                let (mean, log_std) = (out[i * 4 + j], out[i * 4 + 2 + j].clamp(-20.0, 2.0));
                let u = mean + log_std.exp() * eps[i * 2 + j];
                let gauss = -0.5 * eps[i * 2 + j].powi(2)
                    - log_std
                    - 0.5 * (2.0 * std::f64::consts::PI).ln();
                want += gauss - (1.0 - u.tanh().powi(2)).ln();
                assert!((f64::from(a[i * 2 + j]) - u.tanh()).abs() < 1e-6, "action");
            }
            let got = f64::from(logp[i]);
            assert!(
                (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                "row {i}: {got} vs {want}"
            );
        }
    }
}
