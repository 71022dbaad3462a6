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
//! [`burn_flex::Flex`]. Meta-steps and adaptation run by default on [`fast`], the same
//! mathematics on host arrays with a small reverse-mode tape; the burn implementation stays
//! as the reference the tests compare it with ([`meta::Engine`]).

pub mod actor;
pub mod adapt;
pub mod baseline;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod conformance;
pub mod fast;
pub mod fewshot;
#[cfg(feature = "wgpu")]
pub mod gpu;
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
pub use batch::{HostBatch, TaskBatch, TaskBuffer, Trajectory};
pub use config::{LayerKind, MacawConfig, MetaGradient};
pub use layout::ModelLayout;
pub use meta::{MetaLearner, MetaReport};
pub use model::MacawModel;
pub use params::Params;

/// Makes glibc keep freed memory for reuse instead of returning every large block to the
/// operating system. A meta-step allocates and frees hundreds of megabytes of tensors; with
/// glibc's defaults each large tensor is a fresh `mmap` whose pages fault in on first touch,
/// which costs more than the arithmetic on them. Programs that train (the benchmark, the
/// command line) call this once at start; elsewhere it does nothing.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tuning parameters.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

/// The default CPU backend.
pub type Cpu = burn_flex::Flex;
/// The default CPU backend with first-order autodiff.
pub type CpuAutodiff = burn::backend::Autodiff<burn_flex::Flex>;

/// Every error of the crate.
#[derive(Debug, thiserror::Error)]
pub enum MacawError {
    /// A configuration value is out of range.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Input data has the wrong shape or bad values.
    #[error("invalid data: {0}")]
    Data(String),
    /// A model file cannot be read.
    #[error("invalid model file: {0}")]
    ModelFile(#[from] model_file::ModelFileError),
    /// A loss or gradient became NaN or infinite.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// A compute device is missing or unusable.
    #[error("device: {0}")]
    Device(String),
}
