//! A run's configuration: [`TrainConfig`] (written to the run folder as `config.json`) and
//! the choices it is made of (the scale, the learner variant, the adaptation window, the
//! backend), the task-sparsity splits, the reading of a `config.json`, and which of a run's
//! data files are missing.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use macaw_core::baseline::FineTuneConfig;
use macaw_core::MacawConfig;
use serde::{Deserialize, Serialize};

use super::logs::LogCadence;
use crate::data::format::{task_path, Window};
use crate::envs::{EnvName, Family};

/// Scale of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Fits this 2-core machine: standard configuration, fewer steps.
    Default,
    /// The paper's scale: 1,000,000 steps, checkpoints every 10,000.
    Paper,
    /// A few steps, to check that everything runs.
    Smoke,
}

/// Which learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// MACAW as in the paper.
    Macaw,
    /// Meta-behaviour cloning: maximum likelihood in both loops.
    MetaBc,
    /// MACAW with plain layers instead of weight transforms.
    NoWt,
    /// MACAW without the advantage head.
    NoAdvHead,
    /// MACAW with the first-order meta-gradient.
    FirstOrder,
    /// The multi-task baseline with fine-tuning (MT+FT, the paper's Table 4).
    MtFt,
}

/// Which part of each buffer adaptation data comes from (the data-quality ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WindowPart {
    /// The first trajectories (the agent's early, poor behaviour).
    First,
    /// The trajectories around the middle.
    Middle,
    /// The last trajectories (the agent's best behaviour).
    Last,
}

/// Adaptation data (the inner loop in training and the batch at evaluation) from a window of
/// consecutive trajectories of each buffer; the outer loop keeps the whole buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptWindow {
    /// Where.
    pub part: WindowPart,
    /// How many trajectories (500 in the paper, whose buffers hold about 12,500).
    pub trajectories: usize,
}

impl AdaptWindow {
    /// The window as the data module cuts it.
    pub fn window(&self) -> Window {
        match self.part {
            WindowPart::First => Window::First(self.trajectories),
            WindowPart::Middle => Window::Middle(self.trajectories),
            WindowPart::Last => Window::Last(self.trajectories),
        }
    }
}

impl std::str::FromStr for AdaptWindow {
    type Err = String;
    /// `first`, `middle` or `last`, optionally with a trajectory count: `last:500`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (part, n) = s.split_once(':').unwrap_or((s, "500"));
        let part = [
            ("first", WindowPart::First),
            ("middle", WindowPart::Middle),
            ("last", WindowPart::Last),
        ]
        .into_iter()
        .find(|(name, _)| name.eq_ignore_ascii_case(part))
        .map(|(_, p)| p)
        .ok_or_else(|| format!("`{part}` is not first, middle or last"))?;
        let trajectories = n
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("`{n}` is not a positive number of trajectories"))?;
        Ok(Self { part, trajectories })
    }
}

/// The task-sparsity ablation's splits of Cheetah-Vel (appendix D.3): `n` = 20, 10, 5 or 3
/// training tasks (even indices; then every 4th; every 8th; 0, 16, 32), every other task
/// for testing.
pub fn sparse_split(n: usize) -> Result<(Vec<usize>, Vec<usize>)> {
    let stride = match n {
        20 => 2,
        10 => 4,
        5 => 8,
        3 => 16,
        _ => bail!("task sparsity takes 20, 10, 5 or 3 training tasks, not {n}"),
    };
    let (train, test): (Vec<usize>, Vec<usize>) = (0..40).partition(|i| i % stride == 0);
    Ok((train, test))
}

/// Where meta-steps run. Evaluation, export and data collection always run on the CPU.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TrainBackend {
    /// The CPU: the host engine of `macaw_core::host` (two threads).
    #[default]
    Cpu,
    /// A GPU through burn-wgpu (Vulkan, Metal or DX12): burn's implementation of the
    /// meta-step. Needs a build with `--features wgpu`.
    Wgpu,
}

/// Everything a run needs; written to the run folder as `config.json`. Unknown keys are
/// errors (a misspelt key would otherwise be ignored silently).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Task family.
    pub env: String,
    /// Learner variant.
    pub variant: Variant,
    /// MACAW configuration.
    pub macaw: MacawConfig,
    /// Meta-training steps.
    pub steps: u64,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Log losses every this many steps.
    pub log_every: u64,
    /// Folder with the offline data (`<data>/<env>/task-<k>.safetensors`).
    pub data_dir: PathBuf,
    /// Training tasks (default: the family's training split).
    pub train_tasks: Vec<usize>,
    /// Test tasks (default: the family's test split).
    pub test_tasks: Vec<usize>,
    /// Seed of initialisation, sampling and evaluation.
    pub seed: u64,
    /// Adaptation data from a window of each buffer (none: the whole buffer).
    #[serde(default)]
    pub adaptation_window: Option<AdaptWindow>,
    /// Fine-tuning of the multi-task baseline at evaluation (Table 4).
    #[serde(default)]
    pub fine_tune: FineTuneConfig,
}

impl TrainConfig {
    /// When this run writes its log rows.
    pub fn log_cadence(&self) -> LogCadence {
        LogCadence {
            log_every: self.log_every,
            eval_every: self.eval_every,
            steps: self.steps,
        }
    }

    /// The configuration of a preset and variant.
    pub fn new(
        env: EnvName,
        preset: Preset,
        variant: Variant,
        data_dir: PathBuf,
        seed: u64,
    ) -> Self {
        let mut macaw = match variant {
            Variant::MetaBc => MacawConfig::meta_bc(),
            Variant::MtFt => MacawConfig::multitask(),
            _ => MacawConfig::default(),
        };
        match variant {
            Variant::NoWt => macaw.net.layer_kind = macaw_core::LayerKind::Plain,
            Variant::NoAdvHead => macaw.net.advantage_head = false,
            Variant::FirstOrder => macaw.outer.meta_gradient = macaw_core::MetaGradient::FirstOrder,
            // Table 4's footnote: 1e-5 for the Walker's value function, for stability.
            Variant::MtFt if env == EnvName::WalkerParams => macaw.outer.value_lr = 1e-5,
            Variant::Macaw | Variant::MetaBc | Variant::MtFt => {}
        }
        let mut fine_tune = FineTuneConfig::default();
        if env.family() == Family::MetaWorld {
            metaworld_config(variant, &mut macaw, &mut fine_tune);
        }
        let (steps, eval_every, checkpoint_every, log_every) = match preset {
            Preset::Default => (10_000, 1_000, 1_000, 50),
            Preset::Paper => (1_000_000, 10_000, 10_000, 100),
            Preset::Smoke => (4, 2, 2, 1),
        };
        let split = env.split();
        // Cheetah-Dir has two tasks: a meta-batch cannot hold more tasks than there are.
        macaw.outer.tasks_per_step = macaw.outer.tasks_per_step.min(split.train.len());
        Self {
            env: env.as_str().into(),
            variant,
            macaw,
            steps,
            eval_every,
            checkpoint_every,
            log_every,
            data_dir,
            train_tasks: split.train.clone(),
            test_tasks: split.test.clone(),
            seed,
            adaptation_window: None,
            fine_tune,
        }
    }

    /// Uses only `train` for training and `test` for testing, with at most as many tasks per
    /// meta-step as there are training tasks.
    pub fn with_tasks(mut self, train: Vec<usize>, test: Vec<usize>) -> Self {
        let per_step = &mut self.macaw.outer.tasks_per_step;
        *per_step = (*per_step).min(train.len().max(1));
        self.train_tasks = train;
        self.test_tasks = test;
        self
    }

    /// The name of the run folder under `runs/`: `<env>-<variant>[-tasks<n>][-adapt-<part><n>]-seed<s>`.
    pub fn run_name(&self) -> String {
        let variant = serde_json::to_value(self.variant)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default();
        let mut name = format!("{}-{variant}", self.env);
        if let Ok(env) = self.env_name() {
            if self.train_tasks != env.split().train {
                name += &format!("-tasks{}", self.train_tasks.len());
            }
        }
        if let Some(w) = self.adaptation_window {
            let part = serde_json::to_value(w.part)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default();
            name += &format!("-adapt-{part}{}", w.trajectories);
        }
        name + &format!("-seed{}", self.seed)
    }

    /// The family.
    pub fn env_name(&self) -> Result<EnvName> {
        self.env
            .parse::<EnvName>()
            .map_err(|e| anyhow::anyhow!("{e}"))
    }

    /// Checks what would otherwise fail later.
    pub fn validate(&self) -> Result<()> {
        self.macaw.validate()?;
        let env = self.env_name()?;
        crate::limits::count("steps", self.steps, crate::limits::MAX_TRAIN_STEPS)?;
        if self.eval_every == 0 || self.checkpoint_every == 0 || self.log_every == 0 {
            bail!("eval_every, checkpoint_every and log_every must be positive");
        }
        let max_batch = crate::limits::MAX_BATCH;
        for (name, n) in [
            ("macaw.inner.batch_size", self.macaw.inner.batch_size),
            ("macaw.outer.batch_size", self.macaw.outer.batch_size),
        ] {
            crate::limits::count_usize(name, n, max_batch)?;
        }
        for &t in self.train_tasks.iter().chain(&self.test_tasks) {
            env.check_task(t)?;
        }
        if self.train_tasks.is_empty() || self.test_tasks.is_empty() {
            bail!("a run needs at least one training task and one test task");
        }
        if self.variant == Variant::MtFt && self.macaw.net.advantage_head {
            bail!("the multi-task baseline has no advantage head (use its preset config)");
        }
        if self.train_tasks.len() < self.macaw.outer.tasks_per_step {
            bail!(
                "{} training tasks but {} tasks per meta-step",
                self.train_tasks.len(),
                self.macaw.outer.tasks_per_step
            );
        }
        Ok(())
    }
}

/// The Meta-World column of the paper's Tables 4 and 5: MACAW with 3 x 300 networks, 10 tasks
/// per step, advantage coefficient 1e-3, outer value learning rate 1e-6 and inner step sizes
/// starting at 1e-2 (policy) and 1e-4 (value); MT+FT with 3 x 300 networks and value learning
/// rates 1e-6 in training and fine-tuning.
fn metaworld_config(variant: Variant, macaw: &mut MacawConfig, fine_tune: &mut FineTuneConfig) {
    macaw.net.hidden = vec![300; 3];
    macaw.outer.value_lr = 1e-6;
    if variant == Variant::MtFt {
        fine_tune.value_lr = 1e-6;
    } else {
        macaw.outer.tasks_per_step = 10;
        macaw.loss.adv_coef_init = 1e-3;
        macaw.inner.policy_step_size_init = Some(1e-2);
        macaw.inner.value_step_size_init = Some(1e-4);
    }
}

/// Reads a `config.json` (a whole [`TrainConfig`]; unknown keys are errors).
pub fn read_config_file(path: &Path) -> Result<TrainConfig> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a TrainConfig", path.display()))
}

/// The tasks of `config` (training and test, each once, in increasing order) whose data file
/// is missing. The order is `collect`'s own, so that the automatic collection of a whole
/// family gives the data `collect --env <env>` gives (a conditioned agent's episodes go
/// round-robin in this order).
pub fn missing_tasks(config: &TrainConfig) -> Result<Vec<usize>> {
    let env = config.env_name()?;
    let mut missing: Vec<usize> = config
        .train_tasks
        .iter()
        .chain(&config.test_tasks)
        .copied()
        .filter(|&t| !task_path(&config.data_dir, env, t).exists())
        .collect();
    missing.sort_unstable();
    missing.dedup();
    Ok(missing)
}
