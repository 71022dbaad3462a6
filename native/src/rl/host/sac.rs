//! SAC on the host engine, the algorithm of [`crate::rl::sac`] (whose doc gives the
//! defaults) with the same generator use: per update `n x act` normals for the next actions,
//! then `n x act` for the actor's reparameterised sample.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::mlp::{cols_of, concat_cols, HostMlp};
use super::{
    adam, adam_bytes, adam_step, by_halves, critic_step, load_adam, load_critics, load_net,
    net_tensors, sum_grads, tensor_bytes, HostCritics,
};
use crate::rl::agent::{normals, pack, unpack, Agent, Minibatch, UpdateStats};
use crate::rl::nets::widths;
use crate::rl::sac::SacConfig;
use crate::rl::RlError;
use macaw_core::optim::Adam;

const FORMAT: &[u8] = b"macaw-host-sac-1";

/// A tanh-squashed Gaussian sample and what its gradient needs.
pub struct Squashed {
    /// `tanh(u)`, `[rows, act]`.
    pub action: Vec<f32>,
    /// log pi(a|s) with the change-of-variables term, `[rows]`.
    pub logp: Vec<f32>,
    /// `sigma eps` where the log std is inside its clamp, else 0 (`[rows, act]`): the
    /// derivative of `u` with respect to the raw log std.
    pub du_dlog_std: Vec<f32>,
    /// 1 where the raw log std is inside [-20, 2], else 0.
    pub inside: Vec<f32>,
    /// `2 - 4 sigmoid(-2u)` (= 2 tanh u): d log pi / d u.
    pub dlogp_du: Vec<f32>,
}

fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// From the actor's raw output `[rows, 2 act]` (mean, then log std) and standard normal
/// noise `[rows, act]`: the action tanh(mu + sigma eps) and its log-density, computed as
/// [`crate::rl::sac::squashed_sample`] computes them.
pub fn squash(out: &[f32], eps: &[f32], act: usize) -> Squashed {
    let rows = eps.len() / act.max(1);
    let n = rows * act;
    let (mut action, mut du_dlog_std, mut inside, mut dlogp_du) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut logp = vec![0.0; rows];
    let half_ln_2pi = (0.5 * (2.0 * std::f64::consts::PI).ln() * act as f64) as f32;
    for i in 0..rows {
        let (mut gauss, mut squash) = (0.0f32, 0.0f32);
        for j in 0..act {
            let k = i * act + j;
            let raw = out[i * 2 * act + act + j];
            let log_std = raw.clamp(-20.0, 2.0);
            let e = eps[k];
            let sigma_eps = log_std.exp() * e;
            let u = out[i * 2 * act + j] + sigma_eps;
            gauss += -0.5 * (e * e) - log_std;
            squash += 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
            action[k] = u.tanh();
            let within = (-20.0..=2.0).contains(&raw);
            inside[k] = if within { 1.0 } else { 0.0 };
            du_dlog_std[k] = if within { sigma_eps } else { 0.0 };
            let s = 1.0 / (1.0 + (2.0 * u).exp());
            dlogp_du[k] = 2.0 - 4.0 * s;
        }
        logp[i] = (gauss - half_ln_2pi) - squash;
    }
    Squashed {
        action,
        logp,
        du_dlog_std,
        inside,
        dlogp_du,
    }
}

/// SAC's whole state on the host.
pub struct HostSac {
    /// Hyperparameters.
    pub config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    /// Raw output `[mean, log std]`.
    pub actor: HostMlp<f32>,
    /// Online critics.
    pub critics: HostCritics,
    /// Target critics.
    pub target: HostCritics,
    actor_opt: Adam,
    critic_opt: Adam,
    log_alpha: f32,
    alpha_opt: Adam,
    updates: u64,
}

impl HostSac {
    /// A fresh agent, drawn from `rng` as [`crate::rl::sac::Sac::new`] draws it.
    pub fn new(obs_dim: usize, act_dim: usize, config: SacConfig, rng: &mut ChaCha8Rng) -> Self {
        let actor = HostMlp::new(&widths(obs_dim, &config.hidden, 2 * act_dim), rng);
        let critics = HostCritics::new(obs_dim, act_dim, &config.hidden, rng);
        Self {
            actor_opt: adam(&actor.sizes(), config.lr),
            critic_opt: adam(&critics.sizes(), config.lr),
            alpha_opt: adam(&[1], config.lr),
            log_alpha: config.init_alpha.ln() as f32,
            target: critics.clone(),
            config,
            obs_dim,
            act_dim,
            actor,
            critics,
            updates: 0,
        }
    }

    /// The entropy coefficient.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    fn target_entropy(&self) -> f64 {
        self.config.target_entropy.unwrap_or(-(self.act_dim as f64))
    }
}

impl Agent for HostSac {
    fn act(&self, obs: &[f32], explore: bool, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let out = self.actor.apply(obs, 1);
        if explore {
            let eps = normals(self.act_dim, 1.0, rng);
            squash(&out, &eps, self.act_dim).action
        } else {
            out[..self.act_dim].iter().map(|v| v.tanh()).collect()
        }
    }

    fn update(&mut self, b: &Minibatch, rng: &mut ChaCha8Rng) -> UpdateStats {
        let (n, od, ad) = (b.len, self.obs_dim, self.act_dim);
        let eps_next = normals(n * ad, 1.0, rng);
        let eps = normals(n * ad, 1.0, rng);
        let alpha = self.alpha();
        let gamma = self.config.gamma as f32;
        let inv_n = 1.0 / n as f32;
        macaw_core::host::parallel::on_pool(|| {
            // Critic target y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s')),
            // a' ~ pi(.|s'), then the gradient of the sum of both MSEs.
            let (actor, target) = (&self.actor, &self.target);
            let critic_loss =
                critic_step(&mut self.critics, &mut self.critic_opt, b, (od, ad), |r| {
                    let m = r.len();
                    let next = &b.next_obs[r.start * od..r.end * od];
                    let out = actor.apply(next, m);
                    let s = squash(&out, &eps_next[r.start * ad..r.end * ad], ad);
                    let x = concat_cols(next, od, &s.action, ad, m);
                    let [t1, t2] = target.forward(&x, m);
                    (0..m)
                        .map(|i| {
                            let soft_q = t1.output()[i].min(t2.output()[i]) - s.logp[i] * alpha;
                            b.rewards[r.start + i]
                                + (1.0 - b.terminals[r.start + i]) * (soft_q * gamma)
                        })
                        .collect()
                });

            // Actor: minimise alpha log pi(a|s) - min_i Q_i(s, a), a = tanh(mu + sigma eps).
            let parts = by_halves(n, |r| {
                let m = r.len();
                let obs = &b.obs[r.start * od..r.end * od];
                let tape = self.actor.forward(obs, m);
                let s = squash(tape.output(), &eps[r.start * ad..r.end * ad], ad);
                let x = concat_cols(obs, od, &s.action, ad, m);
                let [q1, q2] = self.critics.forward(&x, m);
                let (mut d1, mut d2) = (vec![0.0; m], vec![0.0; m]);
                let (mut loss, mut logp_sum) = (0.0f32, 0.0f32);
                for i in 0..m {
                    let (a, c) = (q1.output()[i], q2.output()[i]);
                    // The smaller critic takes the gradient (ties: the first).
                    if a <= c {
                        d1[i] = -inv_n;
                    } else {
                        d2[i] = -inv_n;
                    }
                    loss += s.logp[i] * alpha - a.min(c);
                    logp_sum += s.logp[i];
                }
                let (_, dx1) = self.critics.q1.backward(&q1, d1, false, true);
                let (_, dx2) = self.critics.q2.backward(&q2, d2, false, true);
                let da1 = cols_of(&dx1.expect("input gradient"), od + ad, od, ad);
                let da2 = cols_of(&dx2.expect("input gradient"), od + ad, od, ad);
                let mut d_out = vec![0.0f32; m * 2 * ad];
                for i in 0..m {
                    for j in 0..ad {
                        let k = i * ad + j;
                        let a = s.action[k];
                        let du = alpha * inv_n * s.dlogp_du[k] + (da1[k] + da2[k]) * (1.0 - a * a);
                        d_out[i * 2 * ad + j] = du;
                        d_out[i * 2 * ad + ad + j] =
                            du * s.du_dlog_std[k] - s.inside[k] * alpha * inv_n;
                    }
                }
                let (g, _) = self.actor.backward(&tape, d_out, true, false);
                (g, loss, logp_sum)
            });
            let actor_loss = parts.iter().map(|p| p.1).sum::<f32>() * inv_n;
            let mean_logp = parts.iter().map(|p| p.2).sum::<f32>() * inv_n;
            let grads = sum_grads(parts.into_iter().map(|p| p.0).collect());
            adam_step(&mut self.actor, &mut self.actor_opt, &grads);

            // Entropy coefficient: loss -log_alpha (log pi + target entropy).
            let grad = -(f64::from(mean_logp) + self.target_entropy()) as f32;
            let mut p = [vec![self.log_alpha]];
            self.alpha_opt.update(&mut p, &[vec![grad]]);
            self.log_alpha = p[0][0];

            self.target.polyak(&self.critics, self.config.tau);
            self.updates += 1;
            UpdateStats {
                critic_loss,
                actor_loss: Some(actor_loss),
                alpha,
            }
        })
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn save(&self) -> Result<Vec<u8>, RlError> {
        let scalars = serde_json::to_vec(&Scalars {
            updates: self.updates,
            log_alpha: self.log_alpha,
        })
        .map_err(|e| RlError::Checkpoint(e.to_string()))?;
        Ok(pack(&[
            FORMAT,
            &scalars,
            &tensor_bytes(&net_tensors(&self.actor)),
            &tensor_bytes(&self.critics.tensors()),
            &tensor_bytes(&self.target.tensors()),
            &adam_bytes(&self.actor_opt),
            &adam_bytes(&self.critic_opt),
            &adam_bytes(&self.alpha_opt),
        ]))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), RlError> {
        let s = unpack(bytes)?;
        if s.len() != 8 || s[0] != FORMAT {
            return Err(RlError::Checkpoint(
                "not a host-engine SAC state (a TD3 checkpoint, or one of `--engine tensor`?)"
                    .into(),
            ));
        }
        let sc: Scalars =
            serde_json::from_slice(s[1]).map_err(|e| RlError::Checkpoint(e.to_string()))?;
        if !sc.log_alpha.is_finite() {
            return Err(RlError::Checkpoint(
                "SAC state: log alpha is not finite".into(),
            ));
        }
        let mut next = HostSac {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            actor: self.actor.clone(),
            critics: self.critics.clone(),
            target: self.target.clone(),
            actor_opt: self.actor_opt.clone(),
            critic_opt: self.critic_opt.clone(),
            log_alpha: sc.log_alpha,
            alpha_opt: self.alpha_opt.clone(),
            updates: sc.updates,
        };
        load_net(&mut next.actor, s[2], "SAC actor")?;
        load_critics(&mut next.critics, s[3], "SAC critics")?;
        load_critics(&mut next.target, s[4], "SAC target critics")?;
        load_adam(&mut next.actor_opt, s[5], "SAC actor optimiser")?;
        load_adam(&mut next.critic_opt, s[6], "SAC critic optimiser")?;
        load_adam(&mut next.alpha_opt, s[7], "SAC alpha optimiser")?;
        *self = next;
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Scalars {
    updates: u64,
    log_alpha: f32,
}
