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
    /// A file or folder could not be read, written or created.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is not a readable tensor file.
    #[error("{path}: {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What the tensor file reader reported.
        source: macaw_core::tensor_file::TensorFileError,
    },
    /// A required tensor is absent from the file.
    #[error("{path}: tensor '{name}' is missing")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
    },
    /// A tensor's shape differs from the one the metadata implies.
    #[error("{path}: tensor '{name}' has shape {got:?}, expected {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The shape it should have.
        expected: Vec<usize>,
        /// The shape it has.
        got: Vec<usize>,
    },
    /// A tensor holds a NaN or infinite value.
    #[error("{path}: tensor '{name}' has a NaN or infinite value at flat index {index}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// Row-major index of the first bad value.
        index: usize,
    },
    /// The metadata is missing or malformed, or does not fit the environment it names.
    #[error("{path}: bad metadata: {message}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The file's format version is not the one this build reads.
    #[error("{path}: format version {found}, this build reads version {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// The version this build reads.
        expected: u32,
    },
    /// The file holds data of another environment family than the one asked for.
    #[error("{path}: data of environment '{found}', expected '{expected}'")]
    EnvMismatch {
        /// The file.
        path: PathBuf,
        /// The family asked for.
        expected: EnvName,
        /// The family named in the file.
        found: String,
    },
    /// The file holds data of another task than the one asked for.
    #[error("{path}: data of task {found}, expected task {expected} (a renamed or copied file?)")]
    TaskMismatch {
        /// The file.
        path: PathBuf,
        /// The task asked for.
        expected: usize,
        /// The task named in the file.
        found: usize,
    },
    /// The contents are inconsistent (checksum, counters, flags or values out of range).
    #[error("{path}: {message}")]
    Invalid {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A collector or learner checkpoint could not be written, read or restored.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A bad configuration or argument, or another failure not tied to one data file.
    #[error("{0}")]
    Config(String),
    /// An environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// An RL agent failed.
    #[error(transparent)]
    Rl(#[from] crate::rl::RlError),
    /// The Meta-World layer failed.
    #[error(transparent)]
    MetaWorld(#[from] crate::envs::metaworld::MetaWorldError),
}
