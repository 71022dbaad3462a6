//! `native fewshot`: appendix C.1's few-shot classification with MAML, weight-transform
//! against plain layers (the work is in [`crate::fewshot`]).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use macaw_core::fewshot::FewShotModel;

use crate::fewshot::{
    generated_split, load_omniglot, train_model, write_outputs, FewShotRun,
    VINYALS_TRAIN_CHARACTERS,
};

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
pub fn run(args: &FewShotArgs) -> Result<()> {
    if args.ways < 2
        || args.shots == 0
        || args.meta_batch == 0
        || args.eval_every == 0
        || args.eval_episodes == 0
    {
        bail!("--ways must be at least 2 and --shots, --meta-batch, --eval-every, --eval-episodes positive");
    }
    use crate::limits::{count_usize, MAX_EPISODES, MAX_SHOTS, MAX_WAYS};
    count_usize("--ways", args.ways, MAX_WAYS)?;
    count_usize("--shots", args.shots, MAX_SHOTS)?;
    count_usize("--meta-batch", args.meta_batch, MAX_EPISODES)?;
    count_usize("--eval-episodes", args.eval_episodes, MAX_EPISODES)?;
    count_usize(
        "--steps",
        args.steps,
        crate::limits::MAX_TRAIN_STEPS as usize,
    )?;
    let split = if args.data == "generated" {
        generated_split(args.seed)
    } else {
        load_omniglot(Path::new(&args.data), VINYALS_TRAIN_CHARACTERS)?
    };
    let classes = split.train.len().min(split.test.len());
    if args.ways > classes {
        bail!(
            "--ways {} is more than the {} classes of the smaller part of the data ({} training, {} test)",
            args.ways,
            classes,
            split.train.len(),
            split.test.len()
        );
    }
    let models = match args.model {
        ModelChoice::Wt => vec![FewShotModel::Wt],
        ModelChoice::Plain => vec![FewShotModel::Plain],
        ModelChoice::PlainWide => vec![FewShotModel::PlainWide],
        ModelChoice::All => vec![
            FewShotModel::Wt,
            FewShotModel::Plain,
            FewShotModel::PlainWide,
        ],
    };
    crate::output::check_fresh(
        ["fewshot.csv", "fewshot.png"].map(|f| args.out.join(f)),
        args.force,
    )?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new((args.steps * models.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {per_sec}  eta {eta}  {msg}")
            .map_err(|e| anyhow!("{e}"))?,
    );
    let settings = FewShotRun {
        ways: args.ways,
        shots: args.shots,
        meta_batch: args.meta_batch,
        steps: args.steps,
        eval_every: args.eval_every,
        eval_episodes: args.eval_episodes,
        seed: args.seed,
    };
    let title = format!(
        "{}-way {}-shot, {} data",
        args.ways,
        args.shots,
        if args.data == "generated" {
            "generated glyph"
        } else {
            "Omniglot"
        }
    );
    let mut rows = Vec::new();
    for m in models {
        rows.extend(train_model(&settings, &split, m, &bar)?);
        write_outputs(&args.out, &rows, &title)?;
    }
    bar.finish();
    println!(
        "wrote {} and {}",
        args.out.join("fewshot.csv").display(),
        args.out.join("fewshot.png").display()
    );
    Ok(())
}
