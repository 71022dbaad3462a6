//! `native finetune`: online fine-tuning after offline adaptation (appendix D.4, Table 2)
//! of a MACAW model or a PEARL checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use macaw_core::{Cpu, MacawModel};

use super::values::env_name_parser;
use crate::envs::EnvName;
use crate::tools::{chosen_model, default_tasks, model_env, read_model, CurveRow};
use crate::train::finetune::{fine_tune_tasks, FineTuneOnline, Procedure};
use crate::train::load_buffers;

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

/// What `finetune` continues: a MACAW model, or a PEARL checkpoint's bytes.
enum Tuned {
    Macaw(Box<MacawModel<Cpu>>),
    Pearl(Vec<u8>),
}

/// The family of a PEARL checkpoint: the one asked for, or that of the run's config.json.
fn pearl_env(checkpoint: &Path, asked: Option<&str>) -> Result<EnvName> {
    let parse = |n: &str| n.parse::<EnvName>().map_err(|e| anyhow::anyhow!("{e}"));
    let path = checkpoint.with_file_name("config.json");
    let trained = match std::fs::read(&path) {
        Ok(bytes) => Some(parse(
            &serde_json::from_slice::<crate::pearl::train::PearlTrainConfig>(&bytes)
                .with_context(|| format!("{} is not a PEARL run's config", path.display()))?
                .env,
        )?),
        Err(_) => None,
    };
    match (asked.map(parse).transpose()?, trained) {
        (Some(a), Some(t)) if a.data_env() != t.data_env() => bail!(
            "the PEARL run in {} was trained on {t}, not {a}",
            path.display()
        ),
        (Some(a), _) => Ok(a),
        (None, Some(t)) => Ok(t),
        (None, None) => bail!(
            "no {} beside the checkpoint to say its family: pass --env",
            path.display()
        ),
    }
}

/// `native finetune`.
pub fn run(models_dir: &Path, a: &FinetuneArgs) -> Result<()> {
    if a.procedure != crate::train::finetune::Procedure::Appendix && a.algo == FinetuneAlgo::Pearl {
        bail!("--procedure chooses MACAW's fine-tuning; PEARL+FT has one procedure (leave it out)");
    }
    let ab = &a.ablation;
    let ablated = ab.value_lr.is_some()
        || ab.policy_lr.is_some()
        || ab.grad_steps.is_some()
        || ab.policy_steps.is_some()
        || ab.warmup_trajectories.is_some()
        || ab.offline_in_pool.is_some();
    if ablated && a.algo == FinetuneAlgo::Pearl {
        bail!(
            "--value-lr, --policy-lr, --grad-steps, --policy-steps, --warmup-trajectories and \
             --offline-in-pool ablate MACAW's fine-tuning; PEARL+FT takes none of them"
        );
    }
    if ab.policy_steps.is_some() && a.procedure != crate::train::finetune::Procedure::Authors {
        bail!(
            "--policy-steps counts the authors' separate policy steps; the appendix's procedure \
             steps both networks together (--grad-steps)"
        );
    }
    for (flag, lr) in [("--value-lr", ab.value_lr), ("--policy-lr", ab.policy_lr)] {
        if let Some(lr) = lr {
            if !(lr.is_finite() && (0.0..=1.0).contains(&lr)) {
                bail!("{flag} must be a learning rate in [0, 1], got {lr}");
            }
        }
    }
    for (flag, n) in [
        ("--grad-steps", ab.grad_steps),
        ("--policy-steps", ab.policy_steps),
        ("--warmup-trajectories", ab.warmup_trajectories),
    ] {
        if let Some(n) = n {
            crate::limits::count_usize(flag, n, 100_000)?;
        }
    }
    crate::limits::count_usize(
        "--eval-rollouts",
        a.eval_rollouts,
        crate::limits::MAX_ROLLOUTS,
    )?;
    if a.report_at.is_empty() {
        bail!("--report-at names no step count");
    }
    crate::output::check_fresh(a.out.iter(), a.force)?;
    let model_path = match (a.algo, &a.model) {
        (FinetuneAlgo::Macaw, asked) => chosen_model(
            asked.as_deref(),
            a.env.as_deref().unwrap_or("cheetah-vel-ood"),
        ),
        (FinetuneAlgo::Pearl, Some(p)) => {
            eprintln!("model: {}", p.display());
            p.clone()
        }
        (FinetuneAlgo::Pearl, None) => {
            let p = PathBuf::from("runs/cheetah-vel-ood-pearl-seed0/checkpoint.bin");
            eprintln!(
                "model: {} (the default; --model chooses another)",
                p.display()
            );
            p
        }
    };
    let (env, learner) = match a.algo {
        FinetuneAlgo::Macaw => {
            let model = read_model(&model_path)?;
            if model.info.task_one_hot > 0 {
                bail!(
                    "{} is a multi-task model; finetune takes a MACAW model",
                    model_path.display()
                );
            }
            (
                model_env(&model, a.env.as_deref())?,
                Tuned::Macaw(Box::new(model)),
            )
        }
        FinetuneAlgo::Pearl => {
            let bytes = std::fs::read(&model_path).with_context(|| {
                format!(
                    "reading the PEARL checkpoint {} (made by `pearl-train`)",
                    model_path.display()
                )
            })?;
            (
                pearl_env(&model_path, a.env.as_deref())?,
                Tuned::Pearl(bytes),
            )
        }
    };
    let tasks = match &learner {
        Tuned::Macaw(model) => default_tasks(a.tasks.as_deref(), &model.info, env),
        Tuned::Pearl(_) => a.tasks.clone().unwrap_or_else(|| env.split().test.clone()),
    };
    for &t in &tasks {
        env.check_task(t)?;
    }
    let mut report_at = a.report_at.clone();
    report_at.sort_unstable();
    report_at.dedup();
    let buffers = load_buffers(&a.data, env, &tasks)?;
    let mut settings = a.procedure.settings(FineTuneOnline {
        report_at: report_at.clone(),
        eval_rollouts: a.eval_rollouts,
        seed: a.seed,
        ablation: crate::train::finetune::Ablation {
            value_lr: ab.value_lr,
            policy_lr: ab.policy_lr,
            policy_steps: ab.policy_steps,
            offline_in_pool: ab.offline_in_pool,
        },
        ..FineTuneOnline::default()
    });
    settings.grad_steps = ab.grad_steps.unwrap_or(settings.grad_steps);
    settings.warmup_trajectories = ab
        .warmup_trajectories
        .unwrap_or(settings.warmup_trajectories);
    if ablated {
        eprintln!(
            "ablation: {:?}; {} gradient steps per trajectory (the authors': value steps) after {} trajectories",
            settings.ablation, settings.grad_steps, settings.warmup_trajectories
        );
    }
    eprintln!(
        "fine-tuning procedure: {}",
        match settings.procedure {
            crate::train::finetune::Procedure::Appendix => "appendix (the paper's D.4)",
            crate::train::finetune::Procedure::Authors => "authors (the authors' code)",
        }
    );
    let curves = match &learner {
        Tuned::Macaw(model) => {
            fine_tune_tasks(env, models_dir, model, &tasks, &buffers, &settings)?
        }
        Tuned::Pearl(checkpoint) => crate::pearl::finetune::fine_tune_tasks(
            env, models_dir, checkpoint, &tasks, &buffers, &settings,
        )
        .with_context(|| format!("fine-tuning PEARL from {}", model_path.display()))?,
    };
    let mut rows = Vec::new();
    print!("task");
    for s in &report_at {
        print!("  {:>9}", format!("+{s}"));
    }
    println!();
    for c in &curves {
        print!("{:>4}", c.task);
        for &(s, r) in &c.returns {
            print!("  {r:>9.1}");
            rows.push(CurveRow {
                task: c.task,
                extra_steps: s,
                ret: r,
            });
        }
        println!();
    }
    print!("mean");
    for (i, _) in report_at.iter().enumerate() {
        let m = curves.iter().map(|c| c.returns[i].1).sum::<f64>() / curves.len().max(1) as f64;
        print!("  {m:>9.1}");
    }
    println!();
    if let Some(out) = &a.out {
        crate::train::write_rows(out, &rows)?;
    }
    Ok(())
}
