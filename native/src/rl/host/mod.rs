//! The collectors' agents on the host engine: SAC and TD3 with their networks as plain
//! row-major slices, the matrix products of `macaw-core`'s host engine (the `gemm` crate) and
//! hand-written backward passes, each update's batch split in two halves that the two cores
//! compute at once (the halves' gradients are summed in a fixed order, so a run does not
//! depend on the scheduling).
//!
//! Why not burn: at the collectors' sizes (batch 256, 2 x 256 hidden) an update through burn's
//! autodiff graph costs about twice its multiply-adds on one core, and it cannot share one
//! update between the cores. The tensor-engine agents ([`crate::rl::sac`],
//! [`crate::rl::td3`]) stay as the reference these are tested against (same
//! initialisation draws, same generator use, the same parameters after updates up to f32
//! rounding: `native/tests/host_agents.rs`) and as `collect --engine tensor`. The speed of
//! both is measured by `native bench-agents`.

pub mod mlp;
pub mod sac;
pub mod td3;

use std::ops::Range;

use macaw_core::config::AdamConfig;
use macaw_core::optim::Adam;
use rand::Rng;
use serde::{Deserialize, Serialize};

use self::mlp::{add_into, concat_cols, HostMlp, Tape};
use super::agent::Minibatch;
use super::nets::widths;
use crate::rl::RlError;

pub use sac::HostSac;
pub use td3::HostTd3;

/// Which implementation of the agents a collection runs (and of the learner a `pearl-train`
/// run trains, [`crate::pearl::engine::PearlEngine`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CollectorEngine {
    /// The host engine: hand-written passes over host memory, both cores on each update.
    #[default]
    Host,
    /// burn's autodiff on the CPU backend (the reference the host engine is tested against).
    Tensor,
}

impl CollectorEngine {
    /// The value `--engine` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            CollectorEngine::Host => "host",
            CollectorEngine::Tensor => "tensor",
        }
    }

    /// The engine of checkpoints written before the choice existed.
    pub fn before_the_choice() -> Self {
        CollectorEngine::Tensor
    }
}

/// Twin Q networks on `[obs, act]`, initialised `q1` then `q2` as
/// [`crate::rl::sac::Critics::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct HostCritics {
    /// First critic (the one TD3's actor maximises).
    pub q1: HostMlp<f32>,
    /// Second critic.
    pub q2: HostMlp<f32>,
}

impl HostCritics {
    /// Fresh critics drawn from `rng`.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], rng: &mut impl Rng) -> Self {
        let w = widths(obs_dim + act_dim, hidden, 1);
        let q1 = HostMlp::new(&w, rng);
        let q2 = HostMlp::new(&w, rng);
        Self { q1, q2 }
    }

    /// Both critics' forward passes on `x = [obs | act]` (`rows` rows; [`concat_cols`]).
    pub fn forward<'x>(&self, x: &'x [f32], rows: usize) -> [Tape<'x, f32>; 2] {
        [self.q1.forward(x, rows), self.q2.forward(x, rows)]
    }

    /// Polyak averaging towards `source`.
    pub fn polyak(&mut self, source: &HostCritics, tau: f64) {
        self.q1.polyak(&source.q1, tau);
        self.q2.polyak(&source.q2, tau);
    }

    /// Parameter tensors, `q1`'s layers then `q2`'s.
    pub fn sizes(&self) -> Vec<usize> {
        [self.q1.sizes(), self.q2.sizes()].concat()
    }

    /// All tensors, `q1`'s then `q2`'s.
    pub fn tensors(&self) -> Vec<&[f32]> {
        self.q1
            .thetas
            .iter()
            .chain(&self.q2.thetas)
            .map(Vec::as_slice)
            .collect()
    }

    /// Replaces every tensor (sizes as [`HostCritics::sizes`]; both critics have one per
    /// layer).
    fn set(&mut self, mut all: Vec<Vec<f32>>) {
        self.q2.thetas = all.split_off(self.q1.widths.len() - 1);
        self.q1.thetas = all;
    }

    /// One Adam step of both critics with the gradients `q1`'s layers then `q2`'s.
    pub fn adam_step(&mut self, opt: &mut Adam, grads: &[Vec<f32>]) {
        let mut all: Vec<Vec<f32>> = std::mem::take(&mut self.q1.thetas);
        all.extend(std::mem::take(&mut self.q2.thetas));
        opt.update(&mut all, grads);
        self.set(all);
    }
}

/// The critics' step of both agents: in each half of the minibatch the targets `y` of its
/// rows (`targets(rows)`), then the gradient of the sum of both critics' MSEs against them;
/// the halves' gradients summed and applied by one Adam step. Returns the loss.
pub fn critic_step(
    critics: &mut HostCritics,
    opt: &mut Adam,
    b: &Minibatch,
    (od, ad): (usize, usize),
    targets: impl Fn(Range<usize>) -> Vec<f32> + Sync,
) -> f32 {
    let inv_n = 1.0 / b.len as f32;
    let parts = by_halves(b.len, |r| {
        let m = r.len();
        let y = targets(r.clone());
        let obs = &b.obs[r.start * od..r.end * od];
        let act = &b.actions[r.start * ad..r.end * ad];
        let x = concat_cols(obs, od, act, ad, m);
        let [q1, q2] = critics.forward(&x, m);
        let (mut d1, mut d2, mut loss) = (vec![0.0; m], vec![0.0; m], [0.0f32; 2]);
        for i in 0..m {
            let (e1, e2) = (q1.output()[i] - y[i], q2.output()[i] - y[i]);
            loss[0] += e1 * e1;
            loss[1] += e2 * e2;
            d1[i] = 2.0 * e1 * inv_n;
            d2[i] = 2.0 * e2 * inv_n;
        }
        let (g1, _) = critics.q1.backward(&q1, d1, true, false);
        let (g2, _) = critics.q2.backward(&q2, d2, true, false);
        (g1.into_iter().chain(g2).collect::<Vec<_>>(), loss)
    });
    let loss = parts.iter().map(|p| p.1[0]).sum::<f32>() * inv_n
        + parts.iter().map(|p| p.1[1]).sum::<f32>() * inv_n;
    let grads = sum_grads(parts.into_iter().map(|p| p.0).collect());
    critics.adam_step(opt, &grads);
    loss
}

/// Adam as both agents use it (PyTorch's formula, beta 0.9 / 0.999, eps 1e-8), one learning
/// rate for every tensor.
pub fn adam(sizes: &[usize], lr: f64) -> Adam {
    Adam::new(sizes, vec![lr; sizes.len()], AdamConfig::default())
}

/// One Adam step of a network.
pub fn adam_step(net: &mut HostMlp<f32>, opt: &mut Adam, grads: &[Vec<f32>]) {
    opt.update(&mut net.thetas, grads);
}

/// `f` of the batch's rows in parts, in order (the caller sums them, e.g. [`sum_grads`]): two
/// halves that the cores compute at once for batches of 64 rows or more, else one part. The
/// parts depend on the size alone.
pub fn by_halves<T: Send>(rows: usize, f: impl Fn(Range<usize>) -> T + Sync) -> Vec<T> {
    if rows < 64 {
        return vec![f(0..rows)];
    }
    let mid = rows / 2;
    let (a, b) = macaw_core::host::parallel::join(|| f(0..mid), || f(mid..rows));
    vec![a, b]
}

/// Gradients of parts, added in order.
pub fn sum_grads(parts: Vec<Vec<Vec<f32>>>) -> Vec<Vec<f32>> {
    let mut it = parts.into_iter();
    let mut total = it.next().expect("at least one part");
    for g in it {
        add_into(&mut total, &g);
    }
    total
}

/// Tensors as little-endian bytes, one after another.
pub fn tensor_bytes(tensors: &[&[f32]]) -> Vec<u8> {
    tensors
        .iter()
        .flat_map(|t| t.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

/// The inverse of [`tensor_bytes`] for tensors of these sizes; the error names `what`.
pub fn bytes_tensors(bytes: &[u8], sizes: &[usize], what: &str) -> Result<Vec<Vec<f32>>, RlError> {
    let total: usize = sizes.iter().sum();
    if bytes.len() != total * 4 {
        return Err(RlError::Checkpoint(format!(
            "{what}: {} bytes, expected {} for tensors of sizes {sizes:?}",
            bytes.len(),
            total * 4
        )));
    }
    let mut out = Vec::with_capacity(sizes.len());
    let mut pos = 0;
    for &n in sizes {
        let t: Vec<f32> = bytes[pos..pos + 4 * n]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        if let Some(i) = t.iter().position(|v| !v.is_finite()) {
            return Err(RlError::Checkpoint(format!(
                "{what}: a NaN or infinite value at flat index {}",
                pos / 4 + i
            )));
        }
        pos += 4 * n;
        out.push(t);
    }
    Ok(out)
}

/// An Adam state as bytes: step count, first moments, second moments.
pub fn adam_bytes(opt: &Adam) -> Vec<u8> {
    let mut out = opt.step.to_le_bytes().to_vec();
    let m: Vec<&[f32]> = opt.m.iter().map(Vec::as_slice).collect();
    let v: Vec<&[f32]> = opt.v.iter().map(Vec::as_slice).collect();
    out.extend(tensor_bytes(&m));
    out.extend(tensor_bytes(&v));
    out
}

/// Restores [`adam_bytes`] into `opt` (same sizes); second moments must not be negative.
pub fn load_adam(opt: &mut Adam, bytes: &[u8], what: &str) -> Result<(), RlError> {
    let sizes: Vec<usize> = opt.m.iter().map(Vec::len).collect();
    let (step, rest) = bytes
        .split_at_checked(8)
        .ok_or_else(|| RlError::Checkpoint(format!("{what}: truncated optimiser state")))?;
    let total: usize = sizes.iter().sum();
    if rest.len() != 8 * total {
        return Err(RlError::Checkpoint(format!(
            "{what}: optimiser state of {} bytes, expected {}",
            bytes.len(),
            8 + 8 * total
        )));
    }
    let (m, v) = rest.split_at(4 * total);
    let m = bytes_tensors(m, &sizes, what)?;
    let v = bytes_tensors(v, &sizes, what)?;
    if v.iter().flatten().any(|&x| x < 0.0) {
        return Err(RlError::Checkpoint(format!(
            "{what}: a negative second moment in the optimiser state"
        )));
    }
    opt.step = u64::from_le_bytes(step.try_into().expect("8 bytes"));
    opt.m = m;
    opt.v = v;
    Ok(())
}

/// A network's tensors restored from [`tensor_bytes`].
pub fn load_net(net: &mut HostMlp<f32>, bytes: &[u8], what: &str) -> Result<(), RlError> {
    net.thetas = bytes_tensors(bytes, &net.sizes(), what)?;
    Ok(())
}

/// Both critics restored from [`tensor_bytes`] of [`HostCritics::tensors`].
pub fn load_critics(c: &mut HostCritics, bytes: &[u8], what: &str) -> Result<(), RlError> {
    let all = bytes_tensors(bytes, &c.sizes(), what)?;
    c.set(all);
    Ok(())
}

/// The tensors of a network for [`tensor_bytes`].
pub fn net_tensors(net: &HostMlp<f32>) -> Vec<&[f32]> {
    net.thetas.iter().map(Vec::as_slice).collect()
}
