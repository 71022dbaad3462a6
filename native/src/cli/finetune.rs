//! `native finetune`: online fine-tuning after offline adaptation (appendix D.4, Table 2)
//! of a MACAW model or a PEARL checkpoint ([`crate::tools`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, ValueEnum};

use super::values::env_name_parser;
use crate::train::finetune::Procedure;

/// Arguments of `native finetune`.
#[derive(Args, Debug, Clone)]
pub struct FinetuneArgs {
    /// Which learner fine-tunes: MACAW (its outer-loop losses) or PEARL (its SAC steps).
    #[arg(long, value_enum, default_value = "macaw")]
    pub algo: FinetuneAlgo,
    /// MACAW: a model file (default: the export of `meta-train --env cheetah-vel-ood`,
    /// runs/cheetah-vel-ood-macaw-seed0/export/model.safetensors, when it exists, else the
    /// committed models/cheetah-vel-ood/model.safetensors); PEARL: a run's checkpoint.bin
    /// (default: that of `pearl-train --env cheetah-vel-ood`). The model used is printed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Task family (default: the model's; for PEARL, the run's config.json beside the
    /// checkpoint).
    #[arg(long, value_parser = env_name_parser())]
    pub env: Option<String>,
    /// Tasks (default: the family's test split).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// Report the return after these numbers of extra environment steps (the last is the
    /// budget); the paper reports 0, 20000 and 200000.
    #[arg(long, value_delimiter = ',', default_value = "0,20000")]
    pub report_at: Vec<u64>,
    /// Deterministic rollouts per reported return (1 to 10,000).
    #[arg(long, default_value_t = 10)]
    pub eval_rollouts: usize,
    /// Offline data folder.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Output file: the curves as CSV (task, extra_steps, return).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
    /// Seed of the offline batch, exploration and updates.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// MACAW's procedure: `appendix` (the paper's D.4: outer-loop learning rates, 100 steps
    /// per trajectory after 5 trajectories) or `authors` (the authors' code: Adam 1e-5 for
    /// both networks, 100 value and 200 policy steps per trajectory after 25 rounds of
    /// burn-in, only online transitions sampled).
    #[arg(long, value_enum, default_value = "appendix")]
    pub procedure: Procedure,
    /// Ablations of MACAW's procedure: each flag replaces one of its settings.
    #[command(flatten)]
    pub ablation: AblationArgs,
}

/// `finetune`'s ablation flags: one setting of the chosen procedure replaced each, to tell
/// which difference between the appendix's and the authors' procedures matters (MACAW only).
#[derive(Args, Debug, Clone, Default)]
pub struct AblationArgs {
    /// The value function's learning rate (appendix: the outer loop's, 1e-5 in the standard
    /// configuration; authors': 1e-5).
    #[arg(long)]
    pub value_lr: Option<f64>,
    /// The policy's learning rate (appendix: the outer loop's, 1e-4 in the standard
    /// configuration; authors': 1e-5).
    #[arg(long)]
    pub policy_lr: Option<f64>,
    /// Value steps per trajectory (both procedures: 100).
    #[arg(long)]
    pub grad_steps: Option<usize>,
    /// Authors' procedure: policy steps per trajectory (its own: twice the value steps).
    #[arg(long)]
    pub policy_steps: Option<usize>,
    /// Trajectories gathered before the first update (appendix: 5; authors': 27).
    #[arg(long)]
    pub warmup_trajectories: Option<usize>,
    /// Whether the updates also sample the offline batch (appendix: true; authors': false).
    #[arg(long)]
    pub offline_in_pool: Option<bool>,
}

/// The learner `finetune` continues.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FinetuneAlgo {
    /// MACAW: adaptation, then the outer-loop losses online (appendix D.4).
    Macaw,
    /// Offline PEARL+FT: inference, then PEARL's steps online.
    Pearl,
}

/// `native finetune`.
pub fn run(models_dir: &Path, a: &FinetuneArgs) -> Result<()> {
    crate::tools::finetune_command(models_dir, a)
}
