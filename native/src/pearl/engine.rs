//! The two implementations of PEARL's learner behind one type: the host engine
//! ([`super::host::HostPearl`], the default) and burn's autodiff
//! ([`super::learner::PearlLearner`], the reference it is tested against). `pearl-train
//! --engine` chooses (the same choice, and the same values, as `collect --engine`); a
//! checkpoint says which wrote it, and [`Learner::load`] reads either.

use rand_chacha::ChaCha8Rng;

use super::agent::PearlAgent;
use super::encoder::ContextSpec;
use super::host::{host_layers, HostPearl};
use super::learner::{PearlBatch, PearlConfig, PearlLearner, PearlStats};
use super::train::PearlBackend;
use crate::data::DataError;
use crate::rl::nets::HostLayer;

/// Which implementation of the learner a run uses (`host` or `tensor`).
pub use crate::rl::host::CollectorEngine as PearlEngine;

/// A PEARL learner on either engine.
pub enum Learner {
    /// The host engine.
    Host(Box<HostPearl>),
    /// burn's autodiff on the CPU backend.
    Tensor(Box<PearlLearner<PearlBackend>>),
}

impl Learner {
    /// A fresh learner on `engine`; both engines draw the same initial networks from `rng`.
    pub fn new(
        engine: PearlEngine,
        config: PearlConfig,
        spec: ContextSpec,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, DataError> {
        Ok(match engine {
            PearlEngine::Host => Learner::Host(Box::new(HostPearl::new(config, spec, rng)?)),
            PearlEngine::Tensor => Learner::Tensor(Box::new(PearlLearner::new(
                config,
                spec,
                rng,
                &Default::default(),
            )?)),
        })
    }

    /// A learner restored from [`Learner::save`]'s bytes or a checkpoint file's (sealed with
    /// its checksum, which is checked), on the engine that wrote them.
    pub fn load(bytes: &[u8]) -> Result<Self, DataError> {
        let payload = match crate::data::durable::unseal(bytes) {
            Ok(Some(payload)) => payload,
            Ok(None) => bytes,
            Err(e) => {
                return Err(DataError::Checkpoint(format!(
                    "a corrupt PEARL checkpoint: {e}"
                )))
            }
        };
        if HostPearl::is_host_checkpoint(payload) {
            Ok(Learner::Host(Box::new(HostPearl::load(payload)?)))
        } else {
            Ok(Learner::Tensor(Box::new(PearlLearner::load(
                payload,
                &Default::default(),
            )?)))
        }
    }

    /// The engine.
    pub fn engine(&self) -> PearlEngine {
        match self {
            Learner::Host(_) => PearlEngine::Host,
            Learner::Tensor(_) => PearlEngine::Tensor,
        }
    }

    /// One gradient step of every network on `b`; `rng` draws z and the policy's actions.
    pub fn step(&mut self, b: &PearlBatch, rng: &mut ChaCha8Rng) -> Result<PearlStats, DataError> {
        match self {
            Learner::Host(l) => l.step(b, rng),
            Learner::Tensor(l) => l.step(b, rng),
        }
    }

    /// The whole state (the engine's own format).
    pub fn save(&self) -> Result<Vec<u8>, DataError> {
        match self {
            Learner::Host(l) => l.save(),
            Learner::Tensor(l) => l.save(),
        }
    }

    /// The parts that act.
    pub fn agent(&self) -> Result<PearlAgent, DataError> {
        match self {
            Learner::Host(l) => l.agent(),
            Learner::Tensor(l) => l.agent(),
        }
    }

    /// Gradient steps done.
    pub fn steps(&self) -> u64 {
        match self {
            Learner::Host(l) => l.steps(),
            Learner::Tensor(l) => l.steps(),
        }
    }

    /// Hyperparameters.
    pub fn config(&self) -> &PearlConfig {
        match self {
            Learner::Host(l) => &l.config,
            Learner::Tensor(l) => &l.config,
        }
    }

    /// Sizes of a context transition.
    pub fn spec(&self) -> ContextSpec {
        match self {
            Learner::Host(l) => l.spec,
            Learner::Tensor(l) => l.spec,
        }
    }

    /// The policy's layers in host memory.
    pub fn policy_layers(&self) -> Vec<HostLayer> {
        match self {
            Learner::Host(l) => host_layers(&l.policy),
            Learner::Tensor(l) => l.policy.host_layers(),
        }
    }

    /// Every parameter of the policy, layer by layer (weights, then bias).
    pub fn policy_params(&self) -> Vec<f32> {
        self.policy_layers()
            .into_iter()
            .flat_map(|(_, _, w, b)| w.into_iter().chain(b))
            .collect()
    }

    /// Every parameter of V's target copy, layer by layer (weights, then bias).
    pub fn target_value_params(&self) -> Vec<f32> {
        match self {
            Learner::Host(l) => l.target_value.thetas.concat(),
            Learner::Tensor(l) => l.target_value.flat_params(),
        }
    }
}
