//! A trained PEARL agent ready to act: the encoder on the CPU, and for each inferred z a
//! deterministic policy (the tanh of the policy's mean) with z folded into the first layer's
//! bias, so acting costs what a MACAW policy's action costs.

use anyhow::{ensure, Context, Result};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use macaw_core::batch::TaskBuffer;
use macaw_core::{Actor, Cpu};

use super::encoder::{ContextEncoder, ContextSpec};
use crate::data::format::select_buffer;
use crate::data::DataError;
use crate::rl::nets::{to_vec, HostLayer, Mlp};
use crate::train::eval::Adaptable;

/// Encoder and policy of a trained PEARL learner, in host memory.
#[derive(Debug)]
pub struct PearlAgent {
    z_dim: usize,
    spec: ContextSpec,
    encoder: ContextEncoder<Cpu>,
    /// Policy layers on `[obs, z]`, output `[mean, log std]`.
    policy: Vec<HostLayer>,
}

/// The context rows of the transitions `idx` of a buffer.
pub fn context_rows(spec: &ContextSpec, buf: &TaskBuffer, idx: &[usize]) -> Vec<f32> {
    let sel = select_buffer(buf, idx);
    spec.rows(&sel.obs, &sel.actions, &sel.rewards, &sel.next_obs)
}

impl PearlAgent {
    /// Copies the encoder and the policy of a learner (any backend) to the CPU.
    pub fn new<B: Backend>(
        z_dim: usize,
        spec: ContextSpec,
        encoder: &ContextEncoder<B>,
        policy: &Mlp<B>,
    ) -> Result<Self, DataError> {
        let policy = policy.host_layers();
        let first_in = policy.first().map_or(0, |l| l.0);
        let last_out = policy.last().map_or(0, |l| l.1);
        if first_in != spec.obs_dim + z_dim || last_out != 2 * spec.act_dim {
            return Err(DataError::Config(format!(
                "a PEARL policy {first_in} -> {last_out} does not fit observations of {}, z of {z_dim} and actions of {}",
                spec.obs_dim, spec.act_dim
            )));
        }
        let encoder = ContextEncoder {
            mlp: Mlp::from_host_layers(&encoder.mlp.host_layers(), &Default::default()),
        };
        Ok(Self {
            z_dim,
            spec,
            encoder,
            policy,
        })
    }

    /// Latent size.
    pub fn z_dim(&self) -> usize {
        self.z_dim
    }

    /// The posterior of z given one task's context rows `[n, width]`: means and variances.
    pub fn posterior(&self, context: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let w = self.spec.width();
        ensure!(
            !context.is_empty(),
            "an empty context: z needs at least one transition"
        );
        ensure!(
            context.len().is_multiple_of(w),
            "a context of {} numbers is not a whole number of transitions of {w}",
            context.len()
        );
        ensure!(
            context.iter().all(|v| v.is_finite()),
            "the context holds NaN or infinite values"
        );
        let n = context.len() / w;
        let t = Tensor::<Cpu, 3>::from_data(
            TensorData::new(context.to_vec(), [1, n, w]),
            &Default::default(),
        );
        let post = self.encoder.posterior(t);
        Ok((to_vec(post.mean), to_vec(post.var)))
    }

    /// The posterior mean of z given one task's context rows `[n, width]`.
    pub fn infer(&self, context: &[f32]) -> Result<Vec<f32>> {
        Ok(self.posterior(context)?.0)
    }

    /// The posterior mean of z from the transitions `idx` of a task's buffer.
    pub fn infer_from(&self, buf: &TaskBuffer, idx: &[usize]) -> Result<Vec<f32>> {
        ensure!(
            buf.obs_dim == self.spec.obs_dim && buf.act_dim == self.spec.act_dim,
            "a buffer of observations {} and actions {} for a PEARL agent of {} and {}",
            buf.obs_dim,
            buf.act_dim,
            self.spec.obs_dim,
            self.spec.act_dim
        );
        self.infer(&context_rows(&self.spec, buf, idx))
    }

    /// The deterministic policy tanh(mean(s, z)) for a fixed z: z's share of the first layer
    /// moves into its bias, and the last layer keeps only the mean's columns.
    pub fn actor(&self, z: &[f32]) -> Result<Actor> {
        ensure!(
            z.len() == self.z_dim,
            "z of size {}, the agent's is {}",
            z.len(),
            self.z_dim
        );
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        let mut layers = self.policy.clone();
        let (_, d_out, w, b) = &mut layers[0];
        for (j, zj) in z.iter().enumerate() {
            let row = &w[(od + j) * *d_out..(od + j + 1) * *d_out];
            for (bk, wk) in b.iter_mut().zip(row) {
                *bk += zj * wk;
            }
        }
        w.truncate(od * *d_out);
        layers[0].0 = od;
        let last = layers.last_mut().expect("at least one layer");
        let (d_in, d_out) = (last.0, last.1);
        last.2 = (0..d_in)
            .flat_map(|r| last.2[r * d_out..r * d_out + ad].to_vec())
            .collect();
        last.3.truncate(ad);
        last.1 = ad;
        Actor::from_dense(layers).context("building the PEARL policy")
    }
}

impl Adaptable for PearlAgent {
    /// The policy at the prior's mean, z = 0.
    fn unadapted(&self) -> Result<Actor> {
        self.actor(&vec![0.0; self.z_dim])
    }

    /// The policy at the posterior mean inferred from the transitions.
    fn adapted(&self, buf: &TaskBuffer, idx: &[usize]) -> Result<Actor> {
        let z = self.infer_from(buf, idx)?;
        self.actor(&z)
    }
}
