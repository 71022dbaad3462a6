//! The model file: safetensors with every tensor under its layout name (file shapes: vectors
//! rank 1) and JSON metadata under the `__metadata__` key `macaw` (format name and version,
//! configuration, sizes, environment id, normalisation). Loads from bytes, so it works in wasm.

use std::collections::HashMap;

use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::model::{layout_for, MacawModel, ModelInfo};
use crate::params::Params;
use crate::tensor_file::{TensorFile, TensorFileError};

/// Format name stored in every model file.
pub const FORMAT: &str = "macaw-model";
/// Current format version.
pub const FORMAT_VERSION: u32 = 1;
/// Metadata key holding the JSON header.
pub const METADATA_KEY: &str = "macaw";

/// Why a model file cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    /// Not a safetensors file, truncated or corrupt.
    #[error(transparent)]
    Container(#[from] TensorFileError),
    /// The `macaw` metadata entry is missing.
    #[error("no `{METADATA_KEY}` metadata: this safetensors file is not a MACAW model")]
    MissingMetadata,
    /// The metadata is not valid JSON of the expected shape.
    #[error("metadata is not valid: {0}")]
    BadMetadata(String),
    /// Another format or a newer version.
    #[error("unsupported format {format} version {version} (this build reads {FORMAT} version {FORMAT_VERSION})")]
    Unsupported {
        /// Format name found.
        format: String,
        /// Version found.
        version: u32,
    },
    /// A tensor the configuration requires is absent.
    #[error("tensor {0} is missing")]
    MissingTensor(String),
    /// A tensor is present that the configuration does not know.
    #[error("unexpected tensor {0} (does the configuration match the file?)")]
    UnexpectedTensor(String),
    /// A tensor has another shape than the configuration implies.
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Shape the layout requires.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor holds NaN or infinite values.
    #[error("tensor {0} contains NaN or infinite values")]
    NonFinite(String),
}

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    format_version: u32,
    #[serde(flatten)]
    info: ModelInfo,
}

/// Checks the observation normalisation of a model's metadata: `obs_mean` and `obs_std`
/// are given together or not at all, each holds `obs_dim` values, every mean is finite and
/// every standard deviation finite and positive (the actor divides by it).
pub fn check_normalization(info: &ModelInfo) -> Result<(), ModelFileError> {
    let bad = |what: String| Err(ModelFileError::BadMetadata(what));
    match (&info.obs_mean, &info.obs_std) {
        (None, None) => return Ok(()),
        (Some(_), None) | (None, Some(_)) => {
            return bad("obs_mean and obs_std must be given together".into())
        }
        (Some(mean), Some(std)) => {
            for (name, v) in [("obs_mean", mean), ("obs_std", std)] {
                if v.len() != info.obs_dim {
                    return bad(format!(
                        "{name} has {} values, obs_dim is {}",
                        v.len(),
                        info.obs_dim
                    ));
                }
            }
            if let Some((i, m)) = mean.iter().enumerate().find(|(_, m)| !m.is_finite()) {
                return bad(format!("obs_mean[{i}] must be finite, got {m}"));
            }
            if let Some((i, s)) = std
                .iter()
                .enumerate()
                .find(|(_, s)| !(s.is_finite() && **s > 0.0))
            {
                return bad(format!("obs_std[{i}] must be positive and finite, got {s}"));
            }
        }
    }
    Ok(())
}

/// Serialises a model to bytes.
pub fn to_bytes<B: Backend>(model: &MacawModel<B>) -> Vec<u8> {
    to_tensor_file(model).to_bytes()
}

/// The model as named tensors with its metadata.
pub fn to_tensor_file<B: Backend>(model: &MacawModel<B>) -> TensorFile {
    let mut file = TensorFile::default();
    for (spec, values) in model.layout.tensors.iter().zip(model.params.to_host()) {
        file.insert(spec.name.clone(), spec.file_shape.clone(), values);
    }
    let header = Header {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        info: model.info.clone(),
    };
    file.metadata = HashMap::from([(
        METADATA_KEY.to_string(),
        serde_json::to_string(&header).expect("serialisable"),
    )]);
    file
}

/// Loads a model from bytes, checking format, configuration, names, shapes and values.
pub fn from_bytes<B: Backend>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<MacawModel<B>, ModelFileError> {
    from_tensor_file(&TensorFile::from_bytes(bytes)?, device)
}

/// A model from named tensors with metadata, with the checks of [`from_bytes`].
pub(crate) fn from_tensor_file<B: Backend>(
    file: &TensorFile,
    device: &B::Device,
) -> Result<MacawModel<B>, ModelFileError> {
    let json = file
        .metadata
        .get(METADATA_KEY)
        .ok_or(ModelFileError::MissingMetadata)?;
    let header: Header =
        serde_json::from_str(json).map_err(|e| ModelFileError::BadMetadata(e.to_string()))?;
    if header.format != FORMAT || header.format_version != FORMAT_VERSION {
        return Err(ModelFileError::Unsupported {
            format: header.format,
            version: header.format_version,
        });
    }
    let info = header.info;
    info.config
        .validate()
        .map_err(|e| ModelFileError::BadMetadata(e.to_string()))?;
    if info.obs_dim == 0 || info.act_dim == 0 {
        return Err(ModelFileError::BadMetadata(
            "observation and action sizes must be positive".into(),
        ));
    }
    if info.task_one_hot >= info.obs_dim {
        return Err(ModelFileError::BadMetadata(format!(
            "task_one_hot ({}) must be smaller than obs_dim ({})",
            info.task_one_hot, info.obs_dim
        )));
    }
    check_normalization(&info)?;
    crate::model::checked_size(&info.config, info.obs_dim, info.act_dim)
        .map_err(|e| ModelFileError::BadMetadata(e.to_string()))?;
    let layout = layout_for(&info.config, info.obs_dim, info.act_dim);
    if let Some(name) = file.tensors.keys().find(|n| layout.index_of(n).is_none()) {
        return Err(ModelFileError::UnexpectedTensor(name.clone()));
    }
    let mut tensors = Vec::with_capacity(layout.tensors.len());
    for spec in &layout.tensors {
        let t = file
            .tensors
            .get(&spec.name)
            .ok_or_else(|| ModelFileError::MissingTensor(spec.name.clone()))?;
        if t.shape != spec.file_shape {
            return Err(ModelFileError::Shape {
                name: spec.name.clone(),
                expected: spec.file_shape.clone(),
                found: t.shape.clone(),
            });
        }
        if t.data.iter().any(|v| !v.is_finite()) {
            return Err(ModelFileError::NonFinite(spec.name.clone()));
        }
        tensors.push(Tensor::from_data(
            TensorData::new(t.data.clone(), spec.shape),
            device,
        ));
    }
    Ok(MacawModel {
        info,
        layout,
        params: Params { tensors },
    })
}
