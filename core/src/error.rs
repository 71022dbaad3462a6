//! The crate's one error type.

use crate::model_file::ModelFileError;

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
    ModelFile(#[from] ModelFileError),
    /// A loss or gradient became NaN or infinite.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// A compute device is missing or unusable.
    #[error("device: {0}")]
    Device(String),
}
