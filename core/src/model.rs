//! A MACAW model: configuration, layout, meta-parameters and what the environment needs to
//! use it (sizes, environment id, observation normalisation).

use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::config::MacawConfig;
use crate::layout::ModelLayout;
use crate::params::Params;
use crate::MacawError;

/// Everything about a model except its tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Environment (task family) the model was trained for, e.g. `cheetah-vel`.
    pub env_id: String,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Observation normalisation applied by the caller before the networks, if any:
    /// `(obs - mean) / std`.
    #[serde(default)]
    pub obs_mean: Option<Vec<f32>>,
    /// See `obs_mean`.
    #[serde(default)]
    pub obs_std: Option<Vec<f32>>,
    /// Meta-training steps taken.
    #[serde(default)]
    pub train_steps: u64,
    /// Configuration.
    pub config: MacawConfig,
}

/// A model with its tensors on backend `B`.
#[derive(Clone, Debug)]
pub struct MacawModel<B: Backend> {
    /// Metadata.
    pub info: ModelInfo,
    /// Layout derived from the metadata.
    pub layout: ModelLayout,
    /// Meta-parameters.
    pub params: Params<B>,
}

/// The layout of a configuration for given sizes.
pub fn layout_for(config: &MacawConfig, obs_dim: usize, act_dim: usize) -> ModelLayout {
    ModelLayout::new(
        &config.net,
        obs_dim,
        act_dim,
        config.inner.step_size_init,
        config.loss.adv_coef_init,
    )
}

impl<B: Backend> MacawModel<B> {
    /// A freshly initialised model.
    pub fn init(
        env_id: &str,
        obs_dim: usize,
        act_dim: usize,
        config: MacawConfig,
        seed: u64,
        device: &B::Device,
    ) -> Result<Self, MacawError> {
        config.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(MacawError::Config(
                "observation and action sizes must be positive".into(),
            ));
        }
        let layout = layout_for(&config, obs_dim, act_dim);
        let params = Params::init(&layout, seed, device);
        let info = ModelInfo {
            env_id: env_id.into(),
            obs_dim,
            act_dim,
            obs_mean: None,
            obs_std: None,
            train_steps: 0,
            config,
        };
        Ok(Self {
            info,
            layout,
            params,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MacawConfig {
        &self.info.config
    }
}
