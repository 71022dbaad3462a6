//! A MACAW model: configuration, layout, meta-parameters and what the environment needs to
//! use it (sizes, environment id, observation normalisation).

use burn::tensor::backend::Backend;
use serde::{Deserialize, Serialize};

use crate::config::MacawConfig;
use crate::error::MacawError;
use crate::layout::ModelLayout;
use crate::params::Params;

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
    /// Size of the one-hot task index appended to the environment's observation (the
    /// multi-task baseline; 0 for MACAW). `obs_dim` includes it; at test time it is zero.
    #[serde(default)]
    pub task_one_hot: usize,
    /// The test tasks of the run that trained the model, which `eval` and `finetune` use
    /// when no tasks are given; `None` for models written before the field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_tasks: Option<Vec<usize>>,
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

/// Largest model the crate builds: 2^28 scalars (1 GiB of f32).
pub const MAX_SCALARS: u64 = 1 << 28;

/// Number of scalars a configuration implies for these sizes, computed in u64 with checked
/// arithmetic (so absurd sizes from a file cannot overflow `usize` on 32-bit targets), or an
/// error when it exceeds [`MAX_SCALARS`].
pub fn checked_size(
    config: &MacawConfig,
    obs_dim: usize,
    act_dim: usize,
) -> Result<u64, MacawError> {
    let too_big = || {
        MacawError::Config(format!(
            "a model of these sizes would exceed {MAX_SCALARS} scalars"
        ))
    };
    // Every tensor of a layer, step sizes included, as its kind defines them.
    let net = &config.net;
    let layer = |d_in: u64, d_out: u64| net.layer_kind.scalars(net, d_in, d_out, true);
    let mlp = |widths: &[u64]| {
        widths
            .windows(2)
            .try_fold(0u64, |acc, w| acc.checked_add(layer(w[0], w[1])?))
    };
    let hidden: Vec<u64> = config.net.hidden.iter().map(|&h| h as u64).collect();
    let (o, a) = (obs_dim as u64, act_dim as u64);
    let with = |first: u64, last: u64| [vec![first], hidden.clone(), vec![last]].concat();
    let mut total = mlp(&with(o, 1))
        .and_then(|v| v.checked_add(mlp(&with(o, a))?))
        .ok_or_else(too_big)?;
    if config.net.advantage_head {
        let last = *hidden.last().unwrap_or(&0);
        let head: Vec<u64> = [
            vec![last.checked_add(a).ok_or_else(too_big)?],
            config.net.head_hidden.iter().map(|&h| h as u64).collect(),
            vec![1],
        ]
        .concat();
        total = total
            .checked_add(mlp(&head).ok_or_else(too_big)? + 1) // the head and the coefficient c
            .ok_or_else(too_big)?;
    }
    if total > MAX_SCALARS {
        return Err(too_big());
    }
    Ok(total)
}

/// The layout of a configuration for given sizes.
pub fn layout_for(config: &MacawConfig, obs_dim: usize, act_dim: usize) -> ModelLayout {
    ModelLayout::new(
        &config.net,
        obs_dim,
        act_dim,
        config.inner.step_size_inits(),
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
        checked_size(&config, obs_dim, act_dim)?;
        let layout = layout_for(&config, obs_dim, act_dim);
        let params = Params::init(&layout, seed, device);
        let info = ModelInfo {
            env_id: env_id.into(),
            obs_dim,
            act_dim,
            obs_mean: None,
            obs_std: None,
            train_steps: 0,
            task_one_hot: 0,
            test_tasks: None,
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
