//! PEARL's learner on the host engine: the step of [`super::learner::PearlLearner`] (whose
//! doc reads it top to bottom) with the networks as plain row-major slices, the matrix
//! products of `macaw-core`'s host engine and hand-written backward passes
//! ([`crate::rl::host`], the collectors' engine), on the pool so that both cores share each
//! product (a product's halves depend on its sizes alone, so a run does not depend on the
//! scheduling).
//!
//! Why: at PEARL's sizes (5 tasks x 256 rows, 3 x 300 hidden) burn's autodiff graph ran at
//! 7-8 steps per second on Cheetah-Vel. The same initialisation draws, the same generator
//! use (z's noise `[tasks, z]`, then the policy's `[rows, act]`) and the same formulas, so
//! the two engines agree up to f32 rounding (`native/tests/pearl.rs` pins this); the tensor
//! engine stays as that reference and as `pearl-train --engine tensor`.

use macaw_core::optim::Adam;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::agent::PearlAgent;
use super::encoder::{ContextEncoder, ContextSpec};
use super::learner::{PearlBatch, PearlConfig, PearlStats};
use super::posterior::MIN_VARIANCE;
use crate::data::DataError;
use crate::rl::agent::{normals, pack, unpack};
use crate::rl::host::mlp::{cols_of, HostMlp};
use crate::rl::host::sac::squash;
use crate::rl::host::{
    adam, adam_bytes, adam_step, load_adam, load_critics, load_net, net_tensors, tensor_bytes,
    HostCritics,
};
use crate::rl::nets::{widths, HostLayer, Mlp};
use macaw_core::Cpu;

/// The first section of a host-engine checkpoint (a tensor-engine one starts with its JSON
/// header).
pub const FORMAT: &[u8] = b"macaw-host-pearl-1";

/// Encoder, policy, twin Q, V and V's target copy in host memory, with one Adam each.
#[derive(Clone, Debug, PartialEq)]
pub struct HostPearl {
    /// Hyperparameters.
    pub config: PearlConfig,
    /// Sizes of a context transition.
    pub spec: ContextSpec,
    /// Context encoder: context width -> hidden -> `[factor means, raw factor variances]`.
    pub encoder: HostMlp<f32>,
    /// Policy on `[obs, z]`, output `[mean, log std]` before the tanh.
    pub policy: HostMlp<f32>,
    /// Twin Q on `[obs, z, action]`.
    pub critics: HostCritics,
    /// V on `[obs, z]`.
    pub value: HostMlp<f32>,
    /// V's target copy.
    pub target_value: HostMlp<f32>,
    encoder_opt: Adam,
    policy_opt: Adam,
    critic_opt: Adam,
    value_opt: Adam,
    steps: u64,
}

/// What a host checkpoint says about itself.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    config: PearlConfig,
    spec: ContextSpec,
    steps: u64,
}

/// burn's overflow-free softplus ([`crate::rl::nets::softplus`]), op for op.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + ((-x.abs()).exp() + 1.0).ln()
}

/// `[a | z]` row by row for `a [rows, ca]` and `z [tasks, cb]`, each task's row of `z`
/// repeated over the task's `per_task` rows (burn's `per_row` and `cat`).
fn with_task_rows(a: &[f32], ca: usize, z: &[f32], cb: usize, per_task: usize) -> Vec<f32> {
    let rows = a.len() / ca.max(1);
    let mut out = Vec::with_capacity(rows * (ca + cb));
    for i in 0..rows {
        let t = i / per_task;
        out.extend_from_slice(&a[i * ca..(i + 1) * ca]);
        out.extend_from_slice(&z[t * cb..(t + 1) * cb]);
    }
    out
}

/// `[a | b]` row by row.
fn cat(a: &[f32], ca: usize, b: &[f32], cb: usize) -> Vec<f32> {
    crate::rl::host::mlp::concat_cols(a, ca, b, cb, a.len() / ca.max(1))
}

/// The layers of a host network as [`crate::rl::nets::Mlp::host_layers`] gives them.
pub fn host_layers(net: &HostMlp<f32>) -> Vec<HostLayer> {
    net.widths
        .windows(2)
        .zip(&net.thetas)
        .map(|(w, theta)| {
            let (d_in, d_out) = (w[0], w[1]);
            let (wt, b) = theta.split_at(d_in * d_out);
            (d_in, d_out, wt.to_vec(), b.to_vec())
        })
        .collect()
}

/// The per-task posterior from the encoder's output `[tasks * n, 2 z]` and what its
/// backward pass needs.
struct Posterior {
    /// Means `[tasks, z]`.
    mean: Vec<f32>,
    /// Variances `[tasks, z]`.
    var: Vec<f32>,
    /// Each factor's precision `1 / var_n`, `[tasks * n, z]`.
    precision: Vec<f32>,
    /// Where the factor's softplus was at or above [`MIN_VARIANCE`] (the clamp passes the
    /// gradient), `[tasks * n, z]`.
    unclamped: Vec<bool>,
    /// Latent size.
    zd: usize,
}

impl Posterior {
    /// The normalised product of each task's `n` factors, as
    /// [`super::posterior::Gaussian::from_factors`] computes it.
    fn from_factors(out: &[f32], tasks: usize, n: usize, zd: usize) -> Self {
        let min = MIN_VARIANCE as f32;
        let (mut precision, mut unclamped) =
            (vec![0.0; tasks * n * zd], vec![false; tasks * n * zd]);
        let (mut mean, mut var) = (vec![0.0; tasks * zd], vec![0.0; tasks * zd]);
        for t in 0..tasks {
            let (mut sum_p, mut sum_mp) = (vec![0.0f32; zd], vec![0.0f32; zd]);
            for r in t * n..(t + 1) * n {
                for j in 0..zd {
                    let sp = softplus(out[r * 2 * zd + zd + j]);
                    let v = sp.max(min);
                    let p = v.recip();
                    precision[r * zd + j] = p;
                    unclamped[r * zd + j] = sp >= min;
                    sum_p[j] += p;
                    sum_mp[j] += out[r * 2 * zd + j] * p;
                }
            }
            for j in 0..zd {
                let v = sum_p[j].recip();
                var[t * zd + j] = v;
                mean[t * zd + j] = sum_mp[j] * v;
            }
        }
        Self {
            mean,
            var,
            precision,
            unclamped,
            zd,
        }
    }

    /// KL(posterior || N(0, I)) summed over the tasks.
    fn kl_sum(&self) -> f32 {
        self.mean
            .iter()
            .zip(&self.var)
            .map(|(&m, &v)| (v + m * m - v.ln()) - 1.0)
            .sum::<f32>()
            * 0.5
    }

    /// The gradient with respect to the encoder's output `[tasks * n, 2 z]` from the
    /// gradients with respect to each task's posterior mean and variance (`[tasks, z]`).
    fn backward(&self, out: &[f32], n: usize, d_mean: &[f32], d_var: &[f32]) -> Vec<f32> {
        let zd = self.zd;
        let tasks = d_mean.len() / zd;
        let mut d_out = vec![0.0f32; tasks * n * 2 * zd];
        for t in 0..tasks {
            for j in 0..zd {
                let k = t * zd + j;
                let v = self.var[k];
                // mean = S_mp v and v = 1 / S_p, with S_mp = sum m_n p_n and S_p = sum p_n.
                let d_smp = d_mean[k] * v;
                let d_v = d_var[k] + d_mean[k] * (self.mean[k] / v);
                let d_sp = -d_v * v * v;
                for r in t * n..(t + 1) * n {
                    let q = r * zd + j;
                    let p = self.precision[q];
                    let m = out[r * 2 * zd + j];
                    d_out[r * 2 * zd + j] = d_smp * p;
                    // p = 1 / var_n; var_n = max(softplus(x), MIN_VARIANCE).
                    let d_p = d_smp * m + d_sp;
                    if self.unclamped[q] {
                        let x = out[r * 2 * zd + zd + j];
                        let sigmoid = 1.0 / (1.0 + (-x).exp());
                        d_out[r * 2 * zd + zd + j] = -d_p * p * p * sigmoid;
                    }
                }
            }
        }
        d_out
    }
}

impl HostPearl {
    /// A fresh learner, drawn from `rng` as [`super::learner::PearlLearner::new`] draws its
    /// networks (encoder, policy, Q1, Q2, V).
    pub fn new(
        config: PearlConfig,
        spec: ContextSpec,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, DataError> {
        config.validate()?;
        if spec.next_obs != config.next_obs_in_context {
            return Err(DataError::Config(format!(
                "the context spec says next observations {}, the configuration {}",
                spec.next_obs, config.next_obs_in_context
            )));
        }
        let (obs_z, act) = (spec.obs_dim + config.z_dim, spec.act_dim);
        let encoder = HostMlp::new(
            &widths(spec.width(), &config.encoder_hidden, 2 * config.z_dim),
            rng,
        );
        let policy = HostMlp::new(&widths(obs_z, &config.hidden, 2 * act), rng);
        let critics = HostCritics::new(obs_z, act, &config.hidden, rng);
        let value = HostMlp::new(&widths(obs_z, &config.hidden, 1), rng);
        let lr = config.lr;
        Ok(Self {
            encoder_opt: adam(&encoder.sizes(), lr),
            policy_opt: adam(&policy.sizes(), lr),
            critic_opt: adam(&critics.sizes(), lr),
            value_opt: adam(&value.sizes(), lr),
            target_value: value.clone(),
            config,
            spec,
            encoder,
            policy,
            critics,
            value,
            steps: 0,
        })
    }

    /// Gradient steps done.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One gradient step of every network on `b`; `rng` draws z and the policy's actions.
    pub fn step(&mut self, b: &PearlBatch, rng: &mut ChaCha8Rng) -> Result<PearlStats, DataError> {
        b.check(&self.spec)?;
        let (t, n, c) = (b.tasks, b.batch_len, b.context_len);
        let (od, ad, zd) = (self.spec.obs_dim, self.spec.act_dim, self.config.z_dim);
        let eps_z = normals(t * zd, 1.0, rng);
        let eps = normals(t * n * ad, 1.0, rng);
        Ok(macaw_core::host::parallel::on_pool(|| {
            self.step_on_pool(b, (t, n, c), (od, ad, zd), &eps_z, &eps)
        }))
    }

    fn step_on_pool(
        &mut self,
        b: &PearlBatch,
        (t, n, c): (usize, usize, usize),
        (od, ad, zd): (usize, usize, usize),
        eps_z: &[f32],
        eps: &[f32],
    ) -> PearlStats {
        let cfg = &self.config;
        let rows = t * n;
        let inv_n = 1.0 / rows as f32;

        // Task inference: the posterior of each task from its context, z drawn from it.
        let enc = self.encoder.forward(&b.context, t * c);
        let post = Posterior::from_factors(enc.output(), t, c, zd);
        let kl = post.kl_sum();
        let z: Vec<f32> = (0..t * zd)
            .map(|k| post.mean[k] + post.var[k].sqrt() * eps_z[k])
            .collect();

        // Q functions and encoder: the Bellman error plus the KL term.
        let next_obs_z = with_task_rows(&b.next_obs, od, &z, zd, n);
        let v_next = self.target_value.apply(&next_obs_z, rows);
        let (scale, gamma) = (cfg.reward_scale as f32, cfg.gamma as f32);
        let y: Vec<f32> = (0..rows)
            .map(|i| b.rewards[i] * scale + (1.0 - b.terminals[i]) * (v_next[i] * gamma))
            .collect();
        let obs_z = with_task_rows(&b.obs, od, &z, zd, n);
        let x = cat(&obs_z, od + zd, &b.actions, ad);
        let [q1, q2] = self.critics.forward(&x, rows);
        let (mut d1, mut d2) = (vec![0.0f32; rows], vec![0.0f32; rows]);
        let (mut sq1, mut sq2, mut q_data) = (0.0f32, 0.0f32, 0.0f32);
        for i in 0..rows {
            let (a, bq) = (q1.output()[i], q2.output()[i]);
            let (e1, e2) = (a - y[i], bq - y[i]);
            sq1 += e1 * e1;
            sq2 += e2 * e2;
            q_data += a.min(bq);
            d1[i] = 2.0 * e1 * inv_n;
            d2[i] = 2.0 * e2 * inv_n;
        }
        let q_loss = sq1 * inv_n + sq2 * inv_n;
        let (g1, dx1) = self.critics.q1.backward(&q1, d1, true, true);
        let (g2, dx2) = self.critics.q2.backward(&q2, d2, true, true);
        let (dx1, dx2) = (dx1.expect("input gradient"), dx2.expect("input gradient"));
        // z's gradient: its columns of the critics' input, summed over each task's rows.
        let w = od + zd + ad;
        let mut dz = vec![0.0f32; t * zd];
        for i in 0..rows {
            for j in 0..zd {
                dz[(i / n) * zd + j] += dx1[i * w + od + j] + dx2[i * w + od + j];
            }
        }
        // Through z = mean + sqrt(var) eps and the KL term to the posterior's parameters.
        let kw = cfg.kl_weight as f32;
        let (mut d_mean, mut d_var) = (vec![0.0f32; t * zd], vec![0.0f32; t * zd]);
        for k in 0..t * zd {
            let (m, v) = (post.mean[k], post.var[k]);
            d_mean[k] = dz[k] + kw * 0.5 * (2.0 * m);
            d_var[k] = dz[k] * eps_z[k] * (0.5 / v.sqrt()) + kw * 0.5 * (1.0 - 1.0 / v);
        }
        let d_enc = post.backward(enc.output(), c, &d_mean, &d_var);
        let (g_enc, _) = self.encoder.backward(&enc, d_enc, true, false);
        // The tapes borrow the inputs only; freed here, before the optimisers run.
        drop((q1, q2));
        let critic_grads: Vec<Vec<f32>> = g1.into_iter().chain(g2).collect();
        self.critics.adam_step(&mut self.critic_opt, &critic_grads);
        adam_step(&mut self.encoder, &mut self.encoder_opt, &g_enc);

        // V and the policy, with z fixed: a fresh reparameterised action a ~ pi(.|s, z).
        let pol = self.policy.forward(&obs_z, rows);
        let out = pol.output();
        let s = squash(out, eps, ad);
        let inv_na = 1.0 / (rows * ad) as f32;
        let (mut gap, mut mean_sq, mut log_std_sq) = (0.0f32, 0.0f32, 0.0f32);
        for i in 0..rows {
            for j in 0..ad {
                let m = out[i * 2 * ad + j];
                let ls = out[i * 2 * ad + ad + j].clamp(-20.0, 2.0);
                let g = m.tanh() - b.actions[i * ad + j];
                gap += g * g;
                mean_sq += m * m;
                log_std_sq += ls * ls;
            }
        }
        let xa = cat(&obs_z, od + zd, &s.action, ad);
        let [q1n, q2n] = self.critics.forward(&xa, rows);
        let v_tape = self.value.forward(&obs_z, rows);
        let (mut dv, mut dq1, mut dq2) =
            (vec![0.0f32; rows], vec![0.0f32; rows], vec![0.0f32; rows]);
        let (mut v_sq, mut q_policy, mut log_pi, mut pl) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for i in 0..rows {
            let (a, bq) = (q1n.output()[i], q2n.output()[i]);
            let q = a.min(bq);
            let e = v_tape.output()[i] - (q - s.logp[i]);
            v_sq += e * e;
            dv[i] = 2.0 * e * inv_n;
            // The smaller critic takes the gradient (ties: the first), as burn's min_pair.
            if a <= bq {
                dq1[i] = -inv_n;
            } else {
                dq2[i] = -inv_n;
            }
            q_policy += q;
            log_pi += s.logp[i];
            pl += s.logp[i] - q;
        }
        let reg = cfg.policy_reg as f32;
        let bc = cfg.bc_weight as f32;
        let regulariser = (mean_sq * inv_na + log_std_sq * inv_na) * reg;
        let mut policy_loss = pl * inv_n + regulariser;
        if cfg.bc_weight > 0.0 {
            policy_loss += gap * inv_na * bc;
        }
        let (_, da1) = self.critics.q1.backward(&q1n, dq1, false, true);
        let (_, da2) = self.critics.q2.backward(&q2n, dq2, false, true);
        let da1 = cols_of(&da1.expect("input gradient"), w, od + zd, ad);
        let da2 = cols_of(&da2.expect("input gradient"), w, od + zd, ad);
        let mut d_out = vec![0.0f32; rows * 2 * ad];
        for i in 0..rows {
            for j in 0..ad {
                let k = i * ad + j;
                let (mi, li) = (i * 2 * ad + j, i * 2 * ad + ad + j);
                let a = s.action[k];
                let du = inv_n * s.dlogp_du[k] + (da1[k] + da2[k]) * (1.0 - a * a);
                let m = out[mi];
                let mut d_m = du + reg * (2.0 * m * inv_na);
                if cfg.bc_weight > 0.0 {
                    let th = m.tanh();
                    d_m += bc * (2.0 * (th - b.actions[k]) * inv_na) * (1.0 - th * th);
                }
                let ls = out[li].clamp(-20.0, 2.0);
                d_out[mi] = d_m;
                d_out[li] =
                    du * s.du_dlog_std[k] + s.inside[k] * (reg * (2.0 * ls * inv_na) - inv_n);
            }
        }
        let (g_pol, _) = self.policy.backward(&pol, d_out, true, false);
        let (g_v, _) = self.value.backward(&v_tape, dv, true, false);
        drop((q1n, q2n, v_tape, pol));
        adam_step(&mut self.value, &mut self.value_opt, &g_v);
        adam_step(&mut self.policy, &mut self.policy_opt, &g_pol);
        self.target_value.polyak(&self.value, self.config.tau);
        self.steps += 1;
        PearlStats {
            q_loss: f64::from(q_loss),
            v_loss: f64::from(v_sq * inv_n),
            policy_loss: f64::from(policy_loss),
            kl: f64::from(kl) / t as f64,
            q_data: f64::from(q_data * inv_n),
            q_policy: f64::from(q_policy * inv_n),
            log_pi: f64::from(log_pi * inv_n),
            action_gap: f64::from(gap * inv_na),
        }
    }

    /// The whole state: networks, V's target, the four Adam states and the step count,
    /// after the section [`FORMAT`].
    pub fn save(&self) -> Result<Vec<u8>, DataError> {
        let header = serde_json::to_vec(&Header {
            config: self.config.clone(),
            spec: self.spec,
            steps: self.steps,
        })
        .map_err(|e| DataError::Checkpoint(e.to_string()))?;
        Ok(pack(&[
            FORMAT,
            &header,
            &tensor_bytes(&net_tensors(&self.encoder)),
            &tensor_bytes(&net_tensors(&self.policy)),
            &tensor_bytes(&self.critics.tensors()),
            &tensor_bytes(&net_tensors(&self.value)),
            &tensor_bytes(&net_tensors(&self.target_value)),
            &adam_bytes(&self.encoder_opt),
            &adam_bytes(&self.policy_opt),
            &adam_bytes(&self.critic_opt),
            &adam_bytes(&self.value_opt),
        ]))
    }

    /// Whether `payload` (unsealed) is a host-engine checkpoint.
    pub fn is_host_checkpoint(payload: &[u8]) -> bool {
        unpack(payload).is_ok_and(|s| s.first() == Some(&FORMAT))
    }

    /// A learner restored from [`HostPearl::save`]'s bytes (unsealed).
    pub fn load(payload: &[u8]) -> Result<Self, DataError> {
        let bad = |m: &str| DataError::Checkpoint(format!("a host-engine PEARL checkpoint: {m}"));
        let s = unpack(payload).map_err(|_| bad("truncated or corrupt"))?;
        if s.len() != 11 || s[0] != FORMAT {
            return Err(bad(&format!("11 sections expected, {} found", s.len())));
        }
        let h: Header = serde_json::from_slice(s[1])
            .map_err(|e| DataError::Checkpoint(format!("PEARL checkpoint header: {e}")))?;
        let mut rng = rand::SeedableRng::seed_from_u64(0);
        let mut l = Self::new(h.config, h.spec, &mut rng)?;
        load_net(&mut l.encoder, s[2], "PEARL encoder")?;
        load_net(&mut l.policy, s[3], "PEARL policy")?;
        load_critics(&mut l.critics, s[4], "PEARL critics")?;
        load_net(&mut l.value, s[5], "PEARL value")?;
        load_net(&mut l.target_value, s[6], "PEARL target value")?;
        load_adam(&mut l.encoder_opt, s[7], "PEARL encoder optimiser")?;
        load_adam(&mut l.policy_opt, s[8], "PEARL policy optimiser")?;
        load_adam(&mut l.critic_opt, s[9], "PEARL critic optimiser")?;
        load_adam(&mut l.value_opt, s[10], "PEARL value optimiser")?;
        l.steps = h.steps;
        Ok(l)
    }

    /// The parts that act: encoder and policy.
    pub fn agent(&self) -> Result<PearlAgent, DataError> {
        let dev = Default::default();
        let encoder = ContextEncoder::<Cpu> {
            mlp: Mlp::from_host_layers(&host_layers(&self.encoder), &dev),
        };
        let policy = Mlp::<Cpu>::from_host_layers(&host_layers(&self.policy), &dev);
        PearlAgent::new(self.config.z_dim, self.spec, &encoder, &policy)
    }
}
