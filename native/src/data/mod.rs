//! Offline data for MACAW: the collector (which trains the RL agents of [`crate::rl`] online),
//! Meta-World's scripted-expert buffers, and the per-task dataset file.
//!
//! See native/README.md, section "Offline data", for the commands, budgets and measurements.

pub mod collect;
pub mod commands;
pub mod durable;
pub mod expert;
pub mod format;
#[cfg(feature = "hdf5")]
pub mod hdf5_import;
pub mod quality;

use std::path::PathBuf;

pub use collect::{Algo, Mode, RunConfig};
pub use format::{
    read_task_data, read_task_data_for, read_task_file, write_task_data, DataMeta, TaskData, Window,
};

use crate::envs::{EnvError, EnvName};

/// Everything that can go wrong reading, writing or collecting data.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Format {
        path: PathBuf,
        source: macaw_core::tensor_file::TensorFileError,
    },
    #[error("{path}: tensor '{name}' is missing")]
    MissingTensor { path: PathBuf, name: String },
    #[error("{path}: tensor '{name}' has shape {got:?}, expected {expected:?}")]
    Shape {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error("{path}: tensor '{name}' has a NaN or infinite value at flat index {index}")]
    NonFinite {
        path: PathBuf,
        name: String,
        index: usize,
    },
    #[error("{path}: bad metadata: {message}")]
    Metadata { path: PathBuf, message: String },
    #[error("{path}: format version {found}, this build reads version {expected}")]
    Version {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("{path}: data of environment '{found}', expected '{expected}'")]
    EnvMismatch {
        path: PathBuf,
        expected: EnvName,
        found: String,
    },
    #[error("{path}: data of task {found}, expected task {expected} (a renamed or copied file?)")]
    TaskMismatch {
        path: PathBuf,
        expected: usize,
        found: usize,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Rl(#[from] crate::rl::RlError),
    #[error(transparent)]
    MetaWorld(#[from] crate::envs::metaworld::MetaWorldError),
}
