//! Meta-training checkpoints: the model (as in a model file, tensors under `model.`) plus
//! Adam's moments (`adam.m.<tensor>`, `adam.v.<tensor>`) and step count, in one safetensors
//! file. Bytes only; the caller writes them atomically (temporary name, then rename).

use std::collections::HashMap;

use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::meta::MetaLearner;
use crate::model::{MacawModel, ModelInfo};
use crate::model_file::{self, ModelFileError};
use crate::optim::Adam;
use crate::tensor_file::TensorFile;
use crate::MacawError;

const KEY: &str = "macaw_checkpoint";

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
/// the returned `Adam` are empty: the caller's learner sets them).
pub fn model_from_bytes<B: Backend>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<(MacawModel<B>, Adam), MacawError> {
    let file = TensorFile::from_bytes(bytes).map_err(ModelFileError::from)?;
    let header: OptimizerHeader = serde_json::from_str(
        file.metadata
            .get(KEY)
            .ok_or_else(|| MacawError::Data("not a checkpoint: no optimiser state".into()))?,
    )
    .map_err(|e| MacawError::Data(format!("checkpoint optimiser header: {e}")))?;
    let mut model_part = TensorFile {
        metadata: file.metadata.clone(),
        ..Default::default()
    };
    model_part.metadata.remove(KEY);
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
            moments.insert(name.clone(), t.data.clone());
        } else {
            return Err(MacawError::Data(format!(
                "unexpected checkpoint tensor {name}"
            )));
        }
    }
    let model = model_file::from_tensor_file::<B>(&model_part, device)?;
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
