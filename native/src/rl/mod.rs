//! The RL agents of this crate: SAC and TD3 with their networks, on the tensor engine
//! ([`sac`], [`td3`], [`nets`]) and on the host engine ([`host`]), behind the [`agent::Agent`]
//! interface. Data collection ([`crate::data`]) trains them online; Offline PEARL
//! ([`crate::pearl`]) builds its actor-critic and its fine-tuning from the same pieces.

pub mod agent;
pub mod host;
pub mod nets;
pub mod sac;
pub mod td3;

/// What can go wrong saving or restoring an agent's or a network's state.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// A state that cannot be recorded or read back (truncated, corrupt, another agent's).
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}
