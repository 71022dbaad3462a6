//! Meta-training checkpoints: the model (as in a model file, tensors under `model.`) plus
//! Adam's moments (`adam.m.<tensor>`, `adam.v.<tensor>`) and step count, in one safetensors
//! file. Bytes only; the caller writes them atomically (temporary name, then rename).
//!
//! Every checkpoint carries a SHA-256 checksum of its contents ([`seal`], metadata key
//! [`CHECKSUM_KEY`]), checked when it is read: a flipped bit anywhere in the tensors or the
//! metadata is an error instead of a different model. A checkpoint without a checksum
//! (written before checksums existed) is refused: it cannot be told apart from a damaged
//! one. On reading, the step count of the optimiser header must equal the model's
//! `train_steps`, and Adam's moments must be finite with `v >= 0`.
//!
//! The same checksum serves other tensor files ([`seal`], [`verify_checksum`]): the native
//! offline data files carry it, and their readers accept files without one.

use std::collections::HashMap;

use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::error::MacawError;
use crate::meta::MetaLearner;
use crate::model::{MacawModel, ModelInfo};
use crate::model_file::{self, ModelFileError};
use crate::optim::Adam;
use crate::tensor_file::TensorFile;

const KEY: &str = "macaw_checkpoint";

/// Metadata key of the checksum: the lowercase hex SHA-256 of [`content_digest`]'s input.
pub const CHECKSUM_KEY: &str = "macaw_sha256";

/// The SHA-256 (lowercase hex) of a tensor file's contents, independent of how the bytes
/// are laid out: every metadata entry but [`CHECKSUM_KEY`] in key order (length-prefixed
/// key and value), then every tensor in name order (length-prefixed name, rank, dimensions,
/// the little-endian bits of its values).
pub fn content_digest(file: &TensorFile) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    h.update(b"macaw-tensor-file-sha256-v1\0");
    let put_str = |h: &mut Sha256, s: &str| {
        h.update((s.len() as u64).to_le_bytes());
        h.update(s.as_bytes());
    };
    let mut keys: Vec<&String> = file
        .metadata
        .keys()
        .filter(|k| k.as_str() != CHECKSUM_KEY)
        .collect();
    keys.sort();
    h.update((keys.len() as u64).to_le_bytes());
    for k in keys {
        put_str(&mut h, k);
        put_str(&mut h, &file.metadata[k]);
    }
    h.update((file.tensors.len() as u64).to_le_bytes());
    let mut chunk = Vec::with_capacity(1 << 16);
    for (name, t) in &file.tensors {
        put_str(&mut h, name);
        h.update((t.shape.len() as u64).to_le_bytes());
        for &d in &t.shape {
            h.update((d as u64).to_le_bytes());
        }
        h.update((t.data.len() as u64).to_le_bytes());
        for part in t.data.chunks(1 << 14) {
            chunk.clear();
            chunk.extend(part.iter().flat_map(|v| v.to_le_bytes()));
            h.update(&chunk);
        }
    }
    hex(&h.finalize())
}

/// The SHA-256 of `bytes`.
pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes).into()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Stores the checksum of `file`'s contents in its metadata ([`CHECKSUM_KEY`]).
pub fn seal(file: &mut TensorFile) {
    let digest = content_digest(file);
    file.metadata.insert(CHECKSUM_KEY.into(), digest);
}

/// Checks the checksum [`seal`] stored: `Ok(true)` when it matches, `Ok(false)` when the
/// file has none, and an error message (both digests) when the contents differ from it.
pub fn verify_checksum(file: &TensorFile) -> Result<bool, String> {
    let Some(stored) = file.metadata.get(CHECKSUM_KEY) else {
        return Ok(false);
    };
    let actual = content_digest(file);
    if &actual == stored {
        Ok(true)
    } else {
        Err(format!(
            "checksum mismatch: the file says sha256 {stored}, its contents hash to {actual}; \
             the file is corrupt"
        ))
    }
}

#[derive(Serialize, Deserialize)]
struct OptimizerHeader {
    step: u64,
}

/// Serialises a learner and its model metadata.
pub fn to_bytes<B: Backend>(info: &ModelInfo, learner: &MetaLearner<B>) -> Vec<u8> {
    let mut info = info.clone();
    info.config = learner.config.clone();
    let model = MacawModel {
        info,
        layout: learner.layout.clone(),
        params: learner.params(),
    };
    model_to_bytes(&model, &learner.optimizer)
}

/// Serialises any model with the Adam state that trains it (meta-learner or multi-task
/// baseline); `train_steps` is taken from the optimiser.
pub fn model_to_bytes<B: Backend>(model: &MacawModel<B>, opt: &Adam) -> Vec<u8> {
    let mut model = model.clone();
    model.info.train_steps = opt.step;
    let inner = model_file::to_tensor_file(&model);
    let mut file = TensorFile {
        metadata: inner.metadata,
        ..Default::default()
    };
    for (name, t) in inner.tensors {
        file.tensors.insert(format!("model.{name}"), t);
    }
    for ((spec, m), v) in model.layout.tensors.iter().zip(&opt.m).zip(&opt.v) {
        file.insert(
            format!("adam.m.{}", spec.name),
            spec.file_shape.clone(),
            m.clone(),
        );
        file.insert(
            format!("adam.v.{}", spec.name),
            spec.file_shape.clone(),
            v.clone(),
        );
    }
    let header = OptimizerHeader { step: opt.step };
    file.metadata.insert(
        KEY.into(),
        serde_json::to_string(&header).expect("serialisable"),
    );
    seal(&mut file);
    file.to_bytes()
}

/// Restores a learner and its model metadata, checking the model part like a model file and
/// every optimiser tensor's presence, shape and values.
pub fn from_bytes<B: Backend>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<(ModelInfo, MetaLearner<B>), MacawError> {
    let (model, adam) = model_from_bytes::<B>(bytes, device)?;
    let mut learner = MetaLearner::new(
        model.layout.clone(),
        model.info.config.clone(),
        model.params.clone(),
    )?;
    learner.optimizer = Adam {
        lrs: learner.optimizer.lrs.clone(),
        config: learner.optimizer.config.clone(),
        ..adam
    };
    Ok((model.info, learner))
}

/// Restores a model and the moments and step count of its optimiser (the learning rates of
/// the returned `Adam` are empty: the caller's learner sets them). Checks the checksum
/// (refusing a checkpoint without one), that the optimiser's step count is the model's
/// `train_steps`, and that the moments are finite with `v >= 0`.
pub fn model_from_bytes<B: Backend>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<(MacawModel<B>, Adam), MacawError> {
    let file = TensorFile::from_bytes(bytes).map_err(ModelFileError::from)?;
    let header = file
        .metadata
        .get(KEY)
        .ok_or_else(|| MacawError::Data("not a checkpoint: no optimiser state".into()))?;
    match verify_checksum(&file) {
        Ok(true) => {}
        Ok(false) => {
            return Err(MacawError::Data(format!(
                "checkpoint without a checksum ('{CHECKSUM_KEY}'): written before checkpoints \
                 carried one, or not by macaw, so it cannot be told apart from a damaged file; \
                 it is refused (delete it and start the run again)"
            )))
        }
        Err(e) => return Err(MacawError::Data(format!("checkpoint {e}"))),
    }
    let header: OptimizerHeader = serde_json::from_str(header)
        .map_err(|e| MacawError::Data(format!("checkpoint optimiser header: {e}")))?;
    let mut model_part = TensorFile {
        metadata: file.metadata.clone(),
        ..Default::default()
    };
    model_part.metadata.remove(KEY);
    model_part.metadata.remove(CHECKSUM_KEY);
    let mut moments: HashMap<String, Vec<f32>> = HashMap::new();
    for (name, t) in &file.tensors {
        if let Some(n) = name.strip_prefix("model.") {
            model_part.tensors.insert(n.to_string(), t.clone());
        } else if name.starts_with("adam.") {
            if t.data.iter().any(|v| !v.is_finite()) {
                return Err(MacawError::Data(format!(
                    "checkpoint tensor {name} is not finite"
                )));
            }
            if name.starts_with("adam.v.") {
                if let Some(i) = t.data.iter().position(|&v| v < 0.0) {
                    return Err(MacawError::Data(format!(
                        "checkpoint tensor {name} has the negative entry {} at {i}: Adam's \
                         second moments are never negative",
                        t.data[i]
                    )));
                }
            }
            moments.insert(name.clone(), t.data.clone());
        } else {
            return Err(MacawError::Data(format!(
                "unexpected checkpoint tensor {name}"
            )));
        }
    }
    let model = model_file::from_tensor_file::<B>(&model_part, device)?;
    if model.info.train_steps != header.step {
        return Err(MacawError::Data(format!(
            "checkpoint optimiser header says step {}, its model says train_steps {}: the \
             file is inconsistent",
            header.step, model.info.train_steps
        )));
    }
    let mut take = |kind: &str, name: &str, n: usize| {
        let key = format!("adam.{kind}.{name}");
        match moments.remove(&key) {
            Some(v) if v.len() == n => Ok(v),
            Some(v) => Err(MacawError::Data(format!(
                "{key} has {} values, expected {n}",
                v.len()
            ))),
            None => Err(MacawError::Data(format!("checkpoint has no tensor {key}"))),
        }
    };
    let mut adam = Adam::new(&[], Vec::new(), model.info.config.outer.adam.clone());
    for spec in &model.layout.tensors {
        adam.m.push(take("m", &spec.name, spec.numel())?);
        adam.v.push(take("v", &spec.name, spec.numel())?);
    }
    adam.step = header.step;
    Ok((model, adam))
}
