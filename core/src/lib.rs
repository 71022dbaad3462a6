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
//! model) -> adaptation on a task's batch -> [`actor`] (actions).
//! All tensor code is generic over a burn backend `B`; the default CPU backend is [`Cpu`].
//! The crate computes MACAW on two engines that tests pin together: the **tensor engine**
//! (burn's tensors and autodiff on any backend, the GPU included) and the **host engine**
//! ([`host`]: host arrays with a small reverse-mode tape), which meta-steps and adapts by
//! default ([`meta::Engine`]).
//!
//! # Adaptation
//!
//! Adaptation is one function, `adapt`, from the meta-parameters and one task's batch to
//! the adapted networks; the meta-model is never changed. Each engine has it at two levels:
//!
//! | returns | host engine | tensor engine |
//! |---|---|---|
//! | the adapted policy, to act | [`Adapter::adapt`] | [`TensorAdapter::adapt`] (async: WebGPU reads back only so) |
//! | the adapted parameters (tests, conformance files) | [`host::HostModel::adapt`] | [`adapt::adapt`] |
//!
//! [`Adapter::adapt_to_plain_model`] turns the host engine's adapted parameters into a model
//! of plain layers for online fine-tuning.
//!
//! Load a model, adapt it on a task's offline batch and act (a tiny untrained model on the
//! synthetic point-goal family here):
//!
//! ```
//! use macaw_core::synthetic::{PointGoal, ACT_DIM, OBS_DIM};
//! use macaw_core::{model_file, Adapter, Cpu, MacawConfig, MacawModel, TensorAdapter};
//! use rand::SeedableRng;
//!
//! let mut config = MacawConfig::default();
//! config.net.hidden = vec![16, 16];
//! config.net.head_hidden = vec![8];
//! config.net.latent_dim = 8;
//! let device = Default::default();
//! let model = MacawModel::<Cpu>::init("point-goal", OBS_DIM, ACT_DIM, config, 0, &device)?;
//! // An exported model file's bytes, loaded back (with every check of the format).
//! let model: MacawModel<Cpu> = model_file::from_bytes(&model_file::to_bytes(&model), &device)?;
//!
//! // One task's offline data, and a batch of 64 of its transitions to adapt on.
//! let buffer = PointGoal::default().behaviour_buffer(3, 10, model.config().loss.gamma, 1);
//! let mut rng = rand::rngs::StdRng::seed_from_u64(0);
//! let batch = buffer.gather(&buffer.uniform_indices(64, &mut rng));
//!
//! let adapter = Adapter::new(model.clone());
//! let mut adapted = adapter.adapt(&batch)?;
//! let obs = [0.5, -0.25];
//! let action = adapted.act(&obs)?;
//! assert_eq!(action.len(), ACT_DIM);
//! assert_ne!(action, adapter.meta_actor().act(&obs)?, "adaptation moves the policy");
//!
//! // The same adaptation on the tensor engine, equal up to rounding.
//! let tensor = TensorAdapter::new(model, &device);
//! let mut twin = futures_lite::future::block_on(tensor.adapt(&batch))?;
//! for (a, b) in action.iter().zip(twin.act(&obs)?) {
//!     assert!((a - b).abs() < 1e-5, "{a} vs {b}");
//! }
//! # Ok::<(), macaw_core::MacawError>(())
//! ```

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
pub mod families;
pub mod fewshot;
#[cfg(feature = "wgpu")]
pub mod gpu;
pub mod host;
mod layer_kind;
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
