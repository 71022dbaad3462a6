//! What the collector needs from an RL agent, the replay minibatch, and checkpoint packing.

use rand_chacha::ChaCha8Rng;

use super::RlError;

/// A minibatch of transitions in host memory, row-major.
#[derive(Clone, Debug, Default)]
pub struct Minibatch {
    /// Rows.
    pub len: usize,
    /// `[len, obs]` (the agent's observation, task conditioning included).
    pub obs: Vec<f32>,
    /// `[len, act]`.
    pub actions: Vec<f32>,
    /// `[len]`.
    pub rewards: Vec<f32>,
    /// `[len, obs]`.
    pub next_obs: Vec<f32>,
    /// `[len]`: 1 where the transition terminated the episode (no bootstrap); time-limit ends
    /// bootstrap as usual.
    pub terminals: Vec<f32>,
}

/// Losses and coefficients of one update (for logging and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Sum of the two critics' mean squared TD errors.
    pub critic_loss: f32,
    /// `None` on TD3 steps without a (delayed) policy update.
    pub actor_loss: Option<f32>,
    /// SAC's entropy coefficient (0 for TD3).
    pub alpha: f32,
}

/// An off-policy agent: act, learn from a minibatch, save and restore its whole state.
pub trait Agent: Send {
    /// One action in [-1, 1]^act for one observation; `explore` adds the algorithm's
    /// exploration (SAC samples, TD3 adds Gaussian noise), otherwise the deterministic action.
    fn act(&self, obs: &[f32], explore: bool, rng: &mut ChaCha8Rng) -> Vec<f32>;
    /// One gradient update.
    fn update(&mut self, batch: &Minibatch, rng: &mut ChaCha8Rng) -> UpdateStats;
    /// Gradient updates done so far.
    fn updates(&self) -> u64;
    /// The whole state: networks, target networks, optimiser moments, entropy coefficient.
    fn save(&self) -> Result<Vec<u8>, RlError>;
    /// Restores a state written by [`Agent::save`] of an agent with the same configuration.
    fn load(&mut self, bytes: &[u8]) -> Result<(), RlError>;
}

/// Concatenates byte sections with u64 length prefixes.
pub fn pack(sections: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend((sections.len() as u64).to_le_bytes());
    for s in sections {
        out.extend((s.len() as u64).to_le_bytes());
        out.extend_from_slice(s);
    }
    out
}

/// The inverse of [`pack`].
pub fn unpack(bytes: &[u8]) -> Result<Vec<&[u8]>, RlError> {
    let bad = || RlError::Checkpoint("truncated or corrupt agent state".into());
    let mut pos = 0usize;
    let read_u64 = |pos: &mut usize| -> Result<u64, RlError> {
        let b = bytes.get(*pos..*pos + 8).ok_or_else(bad)?;
        *pos += 8;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    };
    let n = read_u64(&mut pos)? as usize;
    if n > 1024 {
        return Err(bad());
    }
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let len = read_u64(&mut pos)? as usize;
        let end = pos.checked_add(len).ok_or_else(bad)?;
        out.push(bytes.get(pos..end).ok_or_else(bad)?);
        pos = end;
    }
    if pos != bytes.len() {
        return Err(bad());
    }
    Ok(out)
}

/// Standard normal draws.
pub(crate) fn normals(n: usize, std: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    use rand_distr::{Distribution, StandardNormal};
    (0..n)
        .map(|_| {
            let z: f32 = StandardNormal.sample(rng);
            z * std
        })
        .collect()
}
