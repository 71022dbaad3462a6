//! # macaw-core
//!
//! MACAW (Meta-Actor-Critic with Advantage Weighting, Mitchell et al., ICML 2021): weight-
//! transform networks, the MACAW losses, the inner loop with learned step sizes, the outer
//! loop with exact second-order meta-gradients, and the model file format. Portable: no file
//! system, no physics engine, no threads needed (natively a meta-step uses two); it builds
//! for `wasm32-unknown-unknown`.
//!
//! The data path through the crate:
//! [`batch`] (offline transitions) -> [`meta`] (meta-training) -> [`model_file`] (exported
//! model) -> [`adapt`] (adaptation on a task's batch) -> [`actor`] (actions).
//! All tensor code is generic over a burn backend `B`; the default CPU backend is
//! [`burn_flex::Flex`]. Meta-steps and adaptation run by default on [`host`], the same
//! mathematics on host arrays with a small reverse-mode tape; the burn implementation stays
//! as the reference the tests compare it with ([`meta::Engine`]).

#![warn(missing_docs)]

pub mod actor;
pub mod adapt;
mod backend;
pub mod baseline;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod conformance;
mod error;
pub mod fewshot;
#[cfg(feature = "wgpu")]
pub mod gpu;
pub mod host;
pub mod layers;
pub mod layout;
pub mod losses;
pub mod meta;
pub mod model;
pub mod model_file;
pub mod nets;
pub mod optim;
pub mod params;
pub mod synthetic;
pub mod tensor_file;

pub use actor::{Actor, Adapter, TensorAdapter};
pub use backend::{Cpu, CpuAutodiff};
pub use batch::{HostBatch, TaskBatch, TaskBuffer, Trajectory};
pub use config::{LayerKind, MacawConfig, MetaGradient};
pub use error::MacawError;
pub use host::allocator::tune_allocator;
pub use layout::ModelLayout;
pub use meta::{MetaLearner, MetaReport};
pub use model::MacawModel;
pub use params::Params;
