//! TD3 on the host engine, the algorithm of [`crate::rl::td3`] (whose doc gives the
//! defaults) with the same generator use: per update `n x act` normals of the target policy's
//! smoothing noise.

use rand_chacha::ChaCha8Rng;

use super::mlp::{cols_of, concat_cols, HostMlp};
use super::{
    adam, adam_bytes, adam_step, by_halves, critic_step, load_adam, load_critics, load_net,
    net_tensors, sum_grads, tensor_bytes, HostCritics,
};
use crate::rl::agent::{pack, unpack, Agent, Minibatch, UpdateStats};
use crate::rl::nets::widths;
use crate::rl::td3::Td3Config;
use crate::rl::RlError;
use macaw_core::optim::Adam;

const FORMAT: &[u8] = b"macaw-host-td3-1";

/// TD3's whole state on the host.
pub struct HostTd3 {
    /// Hyperparameters.
    pub config: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    /// Raw output; the action is tanh of it.
    pub actor: HostMlp<f32>,
    /// Online critics.
    pub critics: HostCritics,
    /// Target actor.
    pub target_actor: HostMlp<f32>,
    /// Target critics.
    pub target_critics: HostCritics,
    actor_opt: Adam,
    critic_opt: Adam,
    updates: u64,
}

impl HostTd3 {
    /// A fresh agent, drawn from `rng` as [`crate::rl::td3::Td3::new`] draws it.
    pub fn new(obs_dim: usize, act_dim: usize, config: Td3Config, rng: &mut ChaCha8Rng) -> Self {
        let actor = HostMlp::new(&widths(obs_dim, &config.hidden, act_dim), rng);
        let critics = HostCritics::new(obs_dim, act_dim, &config.hidden, rng);
        Self {
            actor_opt: adam(&actor.sizes(), config.lr),
            critic_opt: adam(&critics.sizes(), config.lr),
            target_actor: actor.clone(),
            target_critics: critics.clone(),
            config,
            obs_dim,
            act_dim,
            actor,
            critics,
            updates: 0,
        }
    }
}

impl Agent for HostTd3 {
    fn act(&self, obs: &[f32], explore: bool, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let a: Vec<f32> = self.actor.apply(obs, 1).iter().map(|v| v.tanh()).collect();
        if !explore {
            return a;
        }
        self.config.explore(a, rng)
    }

    fn update(&mut self, b: &Minibatch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let (n, od, ad) = (b.len, self.obs_dim, self.act_dim);
        let c = self.config.clone();
        let noise = c.smoothing_noise(n * ad, rng);
        let gamma = c.gamma as f32;
        let inv_n = 1.0 / n as f32;
        macaw_core::host::parallel::on_pool(|| {
            // Target y = r + gamma (1 - d) min_i Q'_i(s', clip(pi'(s') + clip(eps), -1, 1)),
            // then the gradient of the sum of both MSEs.
            let (target_actor, target_critics) = (&self.target_actor, &self.target_critics);
            let critic_loss =
                critic_step(&mut self.critics, &mut self.critic_opt, b, (od, ad), |r| {
                    let m = r.len();
                    let next = &b.next_obs[r.start * od..r.end * od];
                    let a_next: Vec<f32> = target_actor
                        .apply(next, m)
                        .iter()
                        .zip(&noise[r.start * ad..r.end * ad])
                        .map(|(u, e)| (u.tanh() + e).clamp(-1.0, 1.0))
                        .collect();
                    let x = concat_cols(next, od, &a_next, ad, m);
                    let [t1, t2] = target_critics.forward(&x, m);
                    (0..m)
                        .map(|i| {
                            let tq = t1.output()[i].min(t2.output()[i]);
                            b.rewards[r.start + i] + (1.0 - b.terminals[r.start + i]) * (tq * gamma)
                        })
                        .collect()
                });
            self.updates += 1;

            // Delayed actor step (maximise Q_1(s, pi(s))) and target updates.
            let mut actor_loss = None;
            if self.updates.is_multiple_of(c.policy_delay) {
                let parts = by_halves(n, |r| {
                    let m = r.len();
                    let obs = &b.obs[r.start * od..r.end * od];
                    let tape = self.actor.forward(obs, m);
                    let a: Vec<f32> = tape.output().iter().map(|u| u.tanh()).collect();
                    let x = concat_cols(obs, od, &a, ad, m);
                    let q1 = self.critics.q1.forward(&x, m);
                    let loss = -q1.output().iter().sum::<f32>();
                    let (_, dx) = self.critics.q1.backward(&q1, vec![-inv_n; m], false, true);
                    let da = cols_of(&dx.expect("input gradient"), od + ad, od, ad);
                    let du: Vec<f32> = da.iter().zip(&a).map(|(d, a)| d * (1.0 - a * a)).collect();
                    let (g, _) = self.actor.backward(&tape, du, true, false);
                    (g, loss)
                });
                actor_loss = Some(parts.iter().map(|p| p.1).sum::<f32>() * inv_n);
                let grads = sum_grads(parts.into_iter().map(|p| p.0).collect());
                adam_step(&mut self.actor, &mut self.actor_opt, &grads);
                self.target_actor.polyak(&self.actor, c.tau);
                self.target_critics.polyak(&self.critics, c.tau);
            }
            UpdateStats {
                critic_loss,
                actor_loss,
                alpha: 0.0,
            }
        })
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn save(&self) -> Result<Vec<u8>, RlError> {
        Ok(pack(&[
            FORMAT,
            &self.updates.to_le_bytes(),
            &tensor_bytes(&net_tensors(&self.actor)),
            &tensor_bytes(&self.critics.tensors()),
            &tensor_bytes(&net_tensors(&self.target_actor)),
            &tensor_bytes(&self.target_critics.tensors()),
            &adam_bytes(&self.actor_opt),
            &adam_bytes(&self.critic_opt),
        ]))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RlError> {
        let s = unpack(bytes)?;
        if s.len() != 8 || s[0] != FORMAT || s[1].len() != 8 {
            return Err(RlError::Checkpoint(
                "not a host-engine TD3 state (a SAC checkpoint, or one of `--engine tensor`?)"
                    .into(),
            ));
        }
        let mut next = HostTd3 {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            actor: self.actor.clone(),
            critics: self.critics.clone(),
            target_actor: self.target_actor.clone(),
            target_critics: self.target_critics.clone(),
            actor_opt: self.actor_opt.clone(),
            critic_opt: self.critic_opt.clone(),
            updates: u64::from_le_bytes(s[1].try_into().expect("8 bytes")),
        };
        load_net(&mut next.actor, s[2], "TD3 actor")?;
        load_critics(&mut next.critics, s[3], "TD3 critics")?;
        load_net(&mut next.target_actor, s[4], "TD3 target actor")?;
        load_critics(&mut next.target_critics, s[5], "TD3 target critics")?;
        load_adam(&mut next.actor_opt, s[6], "TD3 actor optimiser")?;
        load_adam(&mut next.critic_opt, s[7], "TD3 critic optimiser")?;
        *self = next;
        Ok(())
    }
}
