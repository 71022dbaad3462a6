//! `native fewshot`: appendix C.1's few-shot classification with MAML, weight-transform
//! against plain layers ([`crate::fewshot`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};

/// Which model(s) to train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModelChoice {
    /// Weight-transform layers, 128 units, latent 32.
    Wt,
    /// Plain layers, 128 units.
    Plain,
    /// Plain layers, 1150 units.
    PlainWide,
    /// All three, one after the other, on one plot.
    All,
}

/// Arguments of `native fewshot`.
#[derive(Args, Debug, Clone)]
pub struct FewShotArgs {
    /// `generated` for the generated glyph set, or a folder holding Omniglot's
    /// `images_background`/`images_evaluation` (zip archives or unpacked folders).
    #[arg(long, default_value = "generated")]
    pub data: String,
    /// Model(s) to meta-train.
    #[arg(long, value_enum, default_value = "all")]
    pub model: ModelChoice,
    /// Meta-training steps per model.
    #[arg(long, default_value_t = 1000)]
    pub steps: usize,
    /// Classes per episode.
    #[arg(long, default_value_t = 20)]
    pub ways: usize,
    /// Support examples per class.
    #[arg(long, default_value_t = 1)]
    pub shots: usize,
    /// Episodes per meta-step.
    #[arg(long, default_value_t = 8)]
    pub meta_batch: usize,
    /// Evaluate every this many steps.
    #[arg(long, default_value_t = 100)]
    pub eval_every: usize,
    /// Held-out episodes per evaluation.
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Seed of data generation, initialisation and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (fewshot.csv and fewshot.png go there).
    #[arg(long, default_value = "runs/fewshot")]
    pub out: PathBuf,
    /// Replace a fewshot.csv or fewshot.png already in the output folder.
    #[arg(long)]
    pub force: bool,
}

/// `native fewshot`.
pub fn run(a: &FewShotArgs) -> Result<()> {
    crate::fewshot::run(a)
}
