//! TD3 (Fujimoto et al. 2018), read top to bottom in [`Td3::update`].
//!
//! Defaults ([`Td3Config::default`]): actor and two critics 2 x 256 ReLU MLPs, Adam 3e-4
//! for both (the authors' current code; the paper's table says 1e-3), gamma 0.99, Polyak
//! tau 0.005, minibatch 256, target policy smoothing noise N(0, 0.2) clipped to +-0.5,
//! exploration noise N(0, 0.1), actor and target updates every 2nd critic update.

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, GradientsParams, Optimizer};
use burn::tensor::backend::AutodiffBackend;
use burn::tensor::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::agent::{normals, pack, unpack, Agent, Minibatch, UpdateStats};
use super::nets::{self, tensor2, to_vec, Mlp};
use super::sac::Critics;
use super::RlError;

/// TD3's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Td3Config {
    /// Hidden layer widths of the actor and of each critic (1 to 64 layers).
    pub hidden: Vec<usize>,
    /// Adam learning rate of the actor and the critics, in (0, 1].
    pub lr: f64,
    /// Discount factor, in (0, 1].
    pub gamma: f64,
    /// Polyak rate of the target networks, applied at every actor update, in [0, 1].
    pub tau: f64,
    /// Standard deviation of the target policy smoothing noise, in action units (actions lie in
    /// [-1, 1]); at least 0.
    pub policy_noise: f64,
    /// Bound on the smoothing noise's magnitude, in action units; at least 0.
    pub noise_clip: f64,
    /// Standard deviation of the Gaussian noise added to actions while exploring; at least 0.
    pub exploration_noise: f64,
    /// Critic updates per actor and target update, in 1..=1000.
    pub policy_delay: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            exploration_noise: 0.1,
            policy_delay: 2,
        }
    }
}

impl Td3Config {
    /// Checks every number; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::limits::field;
        field::widths("td3.hidden", &self.hidden)?;
        field::lr("td3.lr", self.lr)?;
        field::gamma("td3.gamma", self.gamma)?;
        field::unit("td3.tau", self.tau)?;
        field::non_negative("td3.policy_noise", self.policy_noise)?;
        field::non_negative("td3.noise_clip", self.noise_clip)?;
        field::non_negative("td3.exploration_noise", self.exploration_noise)?;
        if self.policy_delay == 0 || self.policy_delay > 1_000 {
            return Err(format!(
                "td3.policy_delay must be in 1..=1000, got {}",
                self.policy_delay
            ));
        }
        Ok(())
    }
}

impl Td3Config {
    /// The exploring action: `a` plus N(0, exploration_noise) noise, clipped to [-1, 1].
    pub fn explore(&self, a: Vec<f32>, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let noise = normals(a.len(), self.exploration_noise as f32, rng);
        a.iter()
            .zip(noise)
            .map(|(a, e)| (a + e).clamp(-1.0, 1.0))
            .collect()
    }

    /// Target policy smoothing noise of `n` values: N(0, policy_noise) clipped to
    /// +-noise_clip.
    pub fn smoothing_noise(&self, n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let clip = self.noise_clip as f32;
        normals(n, self.policy_noise as f32, rng)
            .into_iter()
            .map(|e| e.clamp(-clip, clip))
            .collect()
    }
}

/// A TD3 agent: deterministic actor and twin critics, each with a target copy.
pub struct Td3<B: AutodiffBackend> {
    /// The hyperparameters it was built with.
    pub config: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    device: B::Device,
    /// Raw output; the action is tanh of it.
    pub actor: Mlp<B>,
    /// The online critics.
    pub critics: Critics<B>,
    /// The target actor (no gradient), Polyak-averaged towards [`Td3::actor`].
    pub target_actor: Mlp<B::InnerBackend>,
    /// The target critics (no gradient), Polyak-averaged towards [`Td3::critics`].
    pub target_critics: Critics<B::InnerBackend>,
    actor_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    critic_opt: OptimizerAdaptor<Adam, Critics<B>, B>,
    updates: u64,
}

impl<B: AutodiffBackend> Td3<B> {
    /// A fresh agent with networks initialised from `rng`; the targets start as copies.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        config: Td3Config,
        rng: &mut ChaCha8Rng,
        device: &B::Device,
    ) -> Self {
        let widths = nets::widths(obs_dim, &config.hidden, act_dim);
        let actor = Mlp::new(&widths, rng, device);
        let critics = Critics::new(obs_dim, act_dim, &config.hidden, rng, device);
        Self {
            target_actor: actor.valid(),
            target_critics: critics.valid(),
            config,
            obs_dim,
            act_dim,
            device: device.clone(),
            actor,
            critics,
            actor_opt: nets::adam().init(),
            critic_opt: nets::adam().init(),
            updates: 0,
        }
    }
}

impl<B: AutodiffBackend> Agent for Td3<B> {
    fn act(&self, obs: &[f32], explore: bool, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let a = to_vec(
            self.actor
                .valid()
                .forward(tensor2(obs.to_vec(), self.obs_dim, &self.device))
                .tanh(),
        );
        if !explore {
            return a;
        }
        self.config.explore(a, rng)
    }

    fn update(&mut self, b: &Minibatch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let (n, od, ad, dev) = (b.len, self.obs_dim, self.act_dim, &self.device);
        let c = &self.config;

        // Target: y = r + gamma (1 - d) min_i Q'_i(s', clip(pi'(s') + clip(eps), -1, 1)).
        let noise = c.smoothing_noise(n * ad, rng);
        let next_obs = tensor2::<B::InnerBackend>(b.next_obs.clone(), od, dev);
        let a_next = (self.target_actor.forward(next_obs.clone()).tanh()
            + tensor2::<B::InnerBackend>(noise, ad, dev))
        .clamp(-1.0, 1.0);
        let (tq1, tq2) = self.target_critics.forward(next_obs, a_next);
        let rewards = tensor2::<B::InnerBackend>(b.rewards.clone(), 1, dev);
        let not_done = tensor2::<B::InnerBackend>(b.terminals.clone(), 1, dev)
            .neg()
            .add_scalar(1.0);
        let y =
            Tensor::<B, 2>::from_inner(rewards + not_done * tq1.min_pair(tq2).mul_scalar(c.gamma));

        // Critic step: sum of the two MSEs.
        let obs = tensor2::<B>(b.obs.clone(), od, dev);
        let actions = tensor2::<B>(b.actions.clone(), ad, dev);
        let (q1, q2) = self.critics.forward(obs.clone(), actions);
        let critic_loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        let critic_loss_value = to_vec(critic_loss.clone())[0];
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        self.critics = self.critic_opt.step(c.lr, self.critics.clone(), grads);
        self.updates += 1;

        // Delayed actor step (maximise Q_1(s, pi(s))) and target updates.
        let mut actor_loss_value = None;
        if self.updates.is_multiple_of(c.policy_delay) {
            let a = self.actor.forward(obs.clone()).tanh();
            let (q1, _) = self.critics.forward(obs, a);
            let actor_loss = q1.mean().neg();
            actor_loss_value = Some(to_vec(actor_loss.clone())[0]);
            let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
            self.actor = self.actor_opt.step(c.lr, self.actor.clone(), grads);
            let (tau, actor, critics) = (c.tau, self.actor.valid(), self.critics.valid());
            self.target_actor = self.target_actor.clone().polyak(&actor, tau);
            self.target_critics = self.target_critics.clone().polyak(&critics, tau);
        }
        UpdateStats {
            critic_loss: critic_loss_value,
            actor_loss: actor_loss_value,
            alpha: 0.0,
        }
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn save(&self) -> Result<Vec<u8>, RlError> {
        let scalars = self.updates.to_le_bytes();
        let actor = nets::module_bytes(&self.actor)?;
        let critics = nets::module_bytes(&self.critics)?;
        let ta = nets::module_bytes(&self.target_actor)?;
        let tc = nets::module_bytes(&self.target_critics)?;
        let aopt = nets::record_bytes::<B, _>(self.actor_opt.to_record())?;
        let copt = nets::record_bytes::<B, _>(self.critic_opt.to_record())?;
        Ok(pack(&[&scalars, &actor, &critics, &ta, &tc, &aopt, &copt]))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RlError> {
        let s = unpack(bytes)?;
        if s.len() != 7 || s[0].len() != 8 {
            return Err(RlError::Checkpoint(
                "not a TD3 state (a SAC checkpoint?)".into(),
            ));
        }
        let dev = self.device.clone();
        self.updates = u64::from_le_bytes(s[0].try_into().expect("8 bytes"));
        self.actor = nets::load_module(self.actor.clone(), s[1], &dev)?;
        self.critics = nets::load_module(self.critics.clone(), s[2], &dev)?;
        self.target_actor = nets::load_module(self.target_actor.clone(), s[3], &dev)?;
        self.target_critics = nets::load_module(self.target_critics.clone(), s[4], &dev)?;
        self.actor_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[5], &dev)?);
        self.critic_opt = nets::adam()
            .init()
            .load_record(nets::load_record::<B, _>(s[6], &dev)?);
        Ok(())
    }
}
