//! PEARL's context encoder: a ReLU MLP that maps one context transition (s, a, r, and s' where
//! asked for) to the parameters of its Gaussian factor over z (means, then variances before
//! softplus), applied to every transition of a task's context independently; the posterior
//! is the product of the factors ([`Gaussian::from_factors`]).

use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;
use rand::Rng;

use super::posterior::Gaussian;
use crate::rl::nets::{widths, Mlp};

/// What one context transition holds: `[s, a, r]`, or `[s, a, r, s']` with `next_obs`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ContextSpec {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Whether the next observation is part of the context.
    pub next_obs: bool,
}

impl ContextSpec {
    /// Numbers per context transition.
    pub fn width(&self) -> usize {
        self.obs_dim + self.act_dim + 1 + if self.next_obs { self.obs_dim } else { 0 }
    }

    /// The context rows of `n` transitions, row-major `[n, width]`, from their parts
    /// (`obs` `[n, obs]`, `actions` `[n, act]`, `rewards` `[n]`, `next_obs` `[n, obs]`, read
    /// only with `next_obs`).
    pub fn rows(
        &self,
        obs: &[f32],
        actions: &[f32],
        rewards: &[f32],
        next_obs: &[f32],
    ) -> Vec<f32> {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut out = Vec::with_capacity(rewards.len() * self.width());
        for (i, &r) in rewards.iter().enumerate() {
            out.extend_from_slice(&obs[i * o..(i + 1) * o]);
            out.extend_from_slice(&actions[i * a..(i + 1) * a]);
            out.push(r);
            if self.next_obs {
                out.extend_from_slice(&next_obs[i * o..(i + 1) * o]);
            }
        }
        out
    }
}

/// The encoder network.
#[derive(Module, Debug)]
pub struct ContextEncoder<B: Backend> {
    /// `context width -> hidden... -> 2 z`.
    pub mlp: Mlp<B>,
}

impl<B: Backend> ContextEncoder<B> {
    /// A freshly initialised encoder for contexts of `spec`, latent size `z_dim`.
    pub fn new(
        spec: ContextSpec,
        hidden: &[usize],
        z_dim: usize,
        rng: &mut impl Rng,
        device: &B::Device,
    ) -> Self {
        Self {
            mlp: Mlp::new(&widths(spec.width(), hidden, 2 * z_dim), rng, device),
        }
    }

    /// Latent size.
    pub fn z_dim(&self) -> usize {
        self.mlp.layers.last().map_or(0, |l| l.weight.dims()[1] / 2)
    }

    /// The posterior of each task from its context `[T, N, width]`.
    pub fn posterior(&self, context: Tensor<B, 3>) -> Gaussian<B> {
        let [t, n, c] = context.dims();
        let z = self.z_dim();
        let out = self.mlp.forward(context.reshape([t * n, c]));
        Gaussian::from_factors(out.reshape([t, n, 2 * z]), z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;
    use macaw_core::Cpu;
    use rand::SeedableRng;

    const SPEC: ContextSpec = ContextSpec {
        obs_dim: 3,
        act_dim: 2,
        next_obs: true,
    };

    #[test]
    fn rows_hold_obs_action_reward_next_obs() {
        assert_eq!(SPEC.width(), 9);
        let plain = ContextSpec {
            next_obs: false,
            ..SPEC
        };
        assert_eq!(plain.width(), 6);
        let obs = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let act = [0.1, 0.2, 0.3, 0.4];
        let rew = [-1.0, -2.0];
        let next = [7.0, 8.0, 9.0, 10.0, 11.0, 12.0];
        let rows = SPEC.rows(&obs, &act, &rew, &next);
        assert_eq!(&rows[..9], &[1.0, 2.0, 3.0, 0.1, 0.2, -1.0, 7.0, 8.0, 9.0]);
        assert_eq!(
            &rows[9..],
            &[4.0, 5.0, 6.0, 0.3, 0.4, -2.0, 10.0, 11.0, 12.0]
        );
        assert_eq!(plain.rows(&obs, &act, &rew, &[]).len(), 12);
    }

    #[test]
    fn posterior_of_a_context_ignores_its_order() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let dev = Default::default();
        let enc = ContextEncoder::<Cpu>::new(SPEC, &[16, 16], 5, &mut rng, &dev);
        assert_eq!(enc.z_dim(), 5);
        // Two tasks of four transitions.
        let rows: Vec<f32> = (0..2 * 4 * 9)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let rows_of = |t: usize, n: usize| rows[(t * 4 + n) * 9..(t * 4 + n + 1) * 9].to_vec();
        let reversed: Vec<f32> = (0..2)
            .flat_map(|t| (0..4).rev().map(move |n| (t, n)))
            .flat_map(|(t, n)| rows_of(t, n))
            .collect();
        let post =
            |v: Vec<f32>| enc.posterior(Tensor::from_data(TensorData::new(v, [2, 4, 9]), &dev));
        let (a, b) = (post(rows.clone()), post(reversed));
        assert_eq!(a.mean.dims(), [2, 5]);
        let host = |t: Tensor<Cpu, 2>| t.into_data().to_vec::<f32>().unwrap();
        for (x, y) in host(a.mean.clone()).iter().zip(host(b.mean)) {
            assert!((x - y).abs() < 1e-5, "mean {x} vs {y}");
        }
        for (x, y) in host(a.var.clone()).iter().zip(host(b.var)) {
            assert!((x - y).abs() < 1e-5 * x.abs().max(1.0), "var {x} vs {y}");
        }
        // More context narrows the posterior: with only the first transition of each task
        // every variance is larger.
        let first: Vec<f32> = (0..2).flat_map(|t| rows_of(t, 0)).collect();
        let one = enc.posterior(Tensor::from_data(TensorData::new(first, [2, 1, 9]), &dev));
        for (wide, narrow) in host(one.var).iter().zip(host(a.var)) {
            assert!(narrow > 0.0 && narrow < *wide, "{narrow} vs {wide}");
        }
    }
}
