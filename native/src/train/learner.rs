//! What a run trains: the MACAW meta-learner (and its variants), or the multi-task baseline.
//! One interface for the training loop: a step on a task minibatch, the current model, and
//! checkpoint bytes (model + Adam moments) to resume from.

use anyhow::{bail, Result};
use burn::tensor::backend::Backend;
use macaw_core::baseline::{with_task_one_hot, MultiTaskLearner};
use macaw_core::batch::{MetaBatch, TaskBatch};
use macaw_core::meta::Engine;
use macaw_core::model::ModelInfo;
use macaw_core::{checkpoint, model_file, Cpu, MacawModel, MetaLearner, MetaReport, Params};

use super::{TrainConfig, Variant};

/// A learner of a run, on backend `B` (the CPU, or a GPU through burn-wgpu).
pub enum Learner<B: Backend = Cpu> {
    /// MACAW, Meta-BC and the ablations.
    Meta {
        /// Metadata of the model being trained.
        info: ModelInfo,
        /// The meta-learner.
        learner: MetaLearner<B>,
    },
    /// The multi-task baseline (observations with a one-hot task index).
    MultiTask {
        /// Metadata (`task_one_hot` = number of training tasks).
        info: ModelInfo,
        /// The learner.
        learner: MultiTaskLearner<B>,
    },
}

impl<B: Backend> Learner<B> {
    /// A fresh learner for a model initialised from `model`.
    pub fn new(model: MacawModel<B>) -> Result<Self> {
        Ok(if model.info.task_one_hot > 0 {
            Self::MultiTask {
                learner: MultiTaskLearner::new(
                    model.layout.clone(),
                    model.info.config.clone(),
                    model.params,
                ),
                info: model.info,
            }
        } else {
            Self::Meta {
                learner: MetaLearner::new(
                    model.layout.clone(),
                    model.info.config.clone(),
                    model.params,
                )?,
                info: model.info,
            }
        })
    }

    /// Restores a learner from checkpoint bytes.
    pub fn from_checkpoint(bytes: &[u8]) -> Result<Self> {
        let device = Default::default();
        let (model, moments) = checkpoint::model_from_bytes::<B>(bytes, &device)?;
        Ok(if model.info.task_one_hot > 0 {
            Self::MultiTask {
                learner: MultiTaskLearner::resume(
                    model.layout.clone(),
                    model.info.config.clone(),
                    model.params,
                    moments,
                ),
                info: model.info,
            }
        } else {
            let (info, learner) = checkpoint::from_bytes::<B>(bytes, &device)?;
            Self::Meta { info, learner }
        })
    }

    /// Computes MACAW meta-steps with `engine` from now on (the multi-task baseline always
    /// runs burn's implementation on `B`).
    pub fn set_engine(&mut self, engine: Engine) {
        if let Self::Meta { learner, .. } = self {
            learner.engine = engine;
        }
    }

    /// The MACAW meta-learner, or an error naming `what` for the multi-task baseline (which
    /// has no meta-learner).
    pub fn meta_mut(&mut self, what: &str) -> Result<&mut MetaLearner<B>> {
        match self {
            Self::Meta { learner, .. } => Ok(learner),
            Self::MultiTask { .. } => {
                bail!("{what} trains MACAW and its variants, not the multi-task baseline")
            }
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        match self {
            Self::Meta { learner, .. } => learner.optimizer.step,
            Self::MultiTask { learner, .. } => learner.optimizer.step,
        }
    }

    /// One training step on a task minibatch. The multi-task baseline trains on the outer
    /// batches only, each with its task's one-hot index appended; it reports its losses as
    /// the outer ones (no inner loop).
    pub fn step(&mut self, batch: &MetaBatch) -> Result<MetaReport> {
        let device = Default::default();
        match self {
            Self::Meta { learner, .. } => Ok(learner.step_host(&batch.inner, &batch.outer)?),
            Self::MultiTask { info, learner } => {
                let padded: Vec<_> = batch
                    .outer
                    .iter()
                    .zip(&batch.tasks)
                    .map(|(b, &t)| with_task_one_hot(b, Some(t), info.task_one_hot))
                    .collect();
                let (value, policy) =
                    learner.step_losses(&TaskBatch::<B>::from_host(&padded, &device)?);
                if !(value.is_finite() && policy.is_finite()) {
                    anyhow::bail!(
                        "multi-task losses are not finite (value {value}, policy {policy}) at step {}",
                        learner.optimizer.step
                    );
                }
                Ok(MetaReport {
                    step: learner.optimizer.step,
                    value_inner: f64::NAN,
                    policy_inner: f64::NAN,
                    value_outer: value,
                    policy_outer: policy,
                })
            }
        }
    }

    /// The model as trained so far, on the CPU (for evaluation, export and the outcome):
    /// the parameters travel through the model file format, exactly.
    pub fn cpu_model(&self) -> Result<MacawModel<Cpu>> {
        Ok(model_file::from_bytes::<Cpu>(
            &model_file::to_bytes(&self.model()),
            &Default::default(),
        )?)
    }

    /// The model as trained so far.
    pub fn model(&self) -> MacawModel<B> {
        let (info, layout, params) = match self {
            Self::Meta { info, learner } => (info, &learner.layout, learner.params()),
            Self::MultiTask { info, learner } => (info, &learner.layout, learner.params.clone()),
        };
        MacawModel {
            info: ModelInfo {
                train_steps: self.steps(),
                ..info.clone()
            },
            layout: layout.clone(),
            params,
        }
    }

    /// The model's metadata (`train_steps` as of the last checkpoint or start).
    pub fn info(&self) -> &ModelInfo {
        match self {
            Self::Meta { info, .. } | Self::MultiTask { info, .. } => info,
        }
    }

    /// Whether every parameter and every Adam moment is finite: an update that overflowed
    /// must not be checkpointed over the last good state.
    pub fn is_finite(&self) -> bool {
        let (params, adam) = match self {
            Self::Meta { learner, .. } => (
                learner
                    .host_params()
                    .iter()
                    .all(|t| t.iter().all(|v| v.is_finite())),
                &learner.optimizer,
            ),
            Self::MultiTask { learner, .. } => (learner.params.all_finite(), &learner.optimizer),
        };
        params
            && adam
                .m
                .iter()
                .chain(&adam.v)
                .all(|t| t.iter().all(|v| v.is_finite()))
    }

    /// Checks that a restored learner belongs to the run `config` describes: the family,
    /// sizes, one-hot width and the whole MACAW configuration equal the run's (the
    /// differences are listed), and its step count is within the run's steps.
    pub fn check_run(&self, config: &TrainConfig) -> Result<()> {
        let info = self.info();
        let env = config.env_name()?;
        let one_hot = if config.variant == Variant::MtFt {
            config.train_tasks.len()
        } else {
            0
        };
        let want = (
            env.as_str(),
            env.obs_dim() + one_hot,
            env.act_dim(),
            one_hot,
        );
        let got = (
            info.env_id.as_str(),
            info.obs_dim,
            info.act_dim,
            info.task_one_hot,
        );
        if want != got {
            bail!(
                "the checkpoint holds a model for {} (observations {}, actions {}, task one-hot \
                 {}), the run's config.json one for {} ({}, {}, {})",
                got.0,
                got.1,
                got.2,
                got.3,
                want.0,
                want.1,
                want.2,
                want.3
            );
        }
        if info.config != config.macaw {
            let diffs = json_differences(
                &serde_json::to_value(&info.config)?,
                &serde_json::to_value(&config.macaw)?,
                "macaw",
            );
            bail!(
                "the checkpoint was trained with another configuration than the run's \
                 config.json: {}",
                diffs.join("; ")
            );
        }
        if self.steps() > config.steps {
            bail!(
                "the checkpoint is at step {}, beyond the run's {} steps",
                self.steps(),
                config.steps
            );
        }
        Ok(())
    }

    /// Tests only: replaces every parameter by NaN (as an overflowing update would), so that
    /// a test can check that such a state is never checkpointed.
    #[doc(hidden)]
    pub fn poison_for_test(&mut self) -> Result<()> {
        let device = Default::default();
        match self {
            Self::Meta { learner, .. } => {
                let nan: Vec<Vec<f32>> = learner
                    .host_params()
                    .iter()
                    .map(|t| vec![f32::NAN; t.len()])
                    .collect();
                let params = Params::from_host(&learner.layout, &nan, &device);
                let mut poisoned =
                    MetaLearner::new(learner.layout.clone(), learner.config.clone(), params)?
                        .with_engine(learner.engine);
                poisoned.optimizer = learner.optimizer.clone();
                *learner = poisoned;
            }
            Self::MultiTask { learner, .. } => {
                let nan: Vec<Vec<f32>> = learner
                    .params
                    .to_host()
                    .iter()
                    .map(|t| vec![f32::NAN; t.len()])
                    .collect();
                learner.params = Params::from_host(&learner.layout, &nan, &device);
            }
        }
        Ok(())
    }

    /// Checkpoint bytes: the model and the optimiser moments.
    pub fn checkpoint(&self) -> Vec<u8> {
        match self {
            Self::Meta { info, learner } => checkpoint::to_bytes(info, learner),
            Self::MultiTask { learner, .. } => {
                checkpoint::model_to_bytes(&self.model(), &learner.optimizer)
            }
        }
    }
}

/// The places where two JSON values differ, as `path: a vs b` (a from the checkpoint).
fn json_differences(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> Vec<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter()
                .flat_map(|k| {
                    let null = Value::Null;
                    json_differences(
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        &format!("{path}.{k}"),
                    )
                })
                .collect()
        }
        _ if a == b => Vec::new(),
        _ => vec![format!(
            "{path} is {a} in the checkpoint, {b} in config.json"
        )],
    }
}
