//! `native eval`: the evaluation protocol on a model (adapt on offline data, roll out),
//! optionally with the rollouts recorded for the demos.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use macaw_core::baseline::FineTuneConfig;
use macaw_core::batch::read_batch_file;
use macaw_core::tensor_file::TensorFile;

use super::values::env_name_parser;
use crate::tools::{chosen_model, default_tasks, model_env, read_model, recording_path};
use crate::train::eval::{self, EvalOptions};
use crate::train::AdaptWindow;

/// Arguments of `native eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Model file (from `meta-train` or `export`; default: the standard run's export
    /// runs/cheetah-vel-macaw-seed0/export/model.safetensors when it exists, else the
    /// committed models/cheetah-vel/model.safetensors). The model used is printed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Task family (default: the model's).
    #[arg(long, value_parser = env_name_parser())]
    pub env: Option<String>,
    /// Tasks (comma separated; default: the family's test split).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<usize>>,
    /// Rollouts per task, each adapted on a fresh draw of `--batch-size` transitions (1 to
    /// 10,000).
    #[arg(long, default_value_t = 10)]
    pub rollouts: usize,
    /// Transitions per adaptation batch (1 to 1,048,576).
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Offline data folder to draw adaptation batches from.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Adapt on the exported batch files `<DIR>/task-<k>.safetensors` instead (one batch per
    /// task, the same for every rollout).
    #[arg(long)]
    pub batches: Option<PathBuf>,
    /// Adapt each of `--tasks` on the offline data of the task at the same place in this
    /// list instead of its own (comma separated, as many as `--tasks`): a control that
    /// shows how much of the adapted return comes from the task's own data.
    #[arg(long, value_delimiter = ',')]
    pub adapt_on_tasks: Option<Vec<usize>>,
    /// Draw adaptation data from a window of each buffer (`first|middle|last[:N]`).
    #[arg(long)]
    pub adapt_window: Option<AdaptWindow>,
    /// Output folder: the first adapted and unadapted rollout of every task, as
    /// `<DIR>/<env>-task<k>-adapted.json` and `-unadapted.json` (the demos replay them).
    #[arg(long, alias = "record")]
    pub out: Option<PathBuf>,
    /// Replace rollout files already in the output folder.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed of the adaptation draws and the rollouts' resets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `native eval`.
pub fn run(models_dir: &Path, a: &EvalArgs) -> Result<()> {
    crate::limits::count_usize("--rollouts", a.rollouts, crate::limits::MAX_ROLLOUTS)?;
    crate::limits::count_usize("--batch-size", a.batch_size, crate::limits::MAX_BATCH)?;
    let path = chosen_model(
        a.model.as_deref(),
        a.env.as_deref().unwrap_or("cheetah-vel"),
    );
    let model = read_model(&path)?;
    let env = model_env(&model, a.env.as_deref())?;
    let tasks = default_tasks(a.tasks.as_deref(), &model.info, env);
    for &t in &tasks {
        env.check_task(t)?;
    }
    if let Some(dir) = &a.out {
        crate::output::check_fresh(
            tasks.iter().flat_map(|&t| {
                ["adapted", "unadapted"].map(|kind| recording_path(dir, env, t, kind))
            }),
            a.force,
        )?;
    }
    let sources = match &a.adapt_on_tasks {
        None => tasks.clone(),
        Some(_) if a.batches.is_some() => {
            bail!("--adapt-on-tasks chooses offline data: it does not combine with --batches")
        }
        Some(other) if other.len() != tasks.len() => bail!(
            "--adapt-on-tasks names {} tasks for the {} tasks evaluated ({}): give one per task, in the same order",
            other.len(),
            tasks.len(),
            tasks.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(",")
        ),
        Some(other) => {
            for &t in other {
                env.check_task(t)?;
            }
            eprintln!(
                "adapting on the data of other tasks: {}",
                tasks
                    .iter()
                    .zip(other)
                    .map(|(t, o)| format!("{t} on {o}'s"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            other.clone()
        }
    };
    let (buffers, rollouts) = match &a.batches {
        Some(dir) => {
            let obs = model.info.obs_dim - model.info.task_one_hot;
            let buffers = tasks
                .iter()
                .map(|&t| {
                    let path = dir.join(format!("task-{t}.safetensors"));
                    let bytes = std::fs::read(&path)
                        .with_context(|| format!("reading the batch {}", path.display()))?;
                    let file = TensorFile::from_bytes(&bytes)
                        .with_context(|| format!("{} is not a batch file", path.display()))?;
                    let batch = read_batch_file(&file, 0, obs, model.info.act_dim)
                        .with_context(|| format!("reading {}", path.display()))?;
                    // Drawing batch.len rows uniformly reorders the batch; the adaptation
                    // losses do not depend on the order.
                    Ok(macaw_core::TaskBuffer::from_batch(&batch))
                })
                .collect::<Result<Vec<_>>>()?;
            (buffers, 1)
        }
        None => {
            let data = crate::train::load_task_data(&a.data, env, &sources)
                .context("adaptation data (or pass --batches)")?
                .into_iter()
                .map(|d| match a.adapt_window {
                    Some(w) => d.window(w.window()),
                    None => d.buffer,
                })
                .collect();
            (data, a.rollouts)
        }
    };
    let batch_size = match &a.batches {
        Some(_) => buffers.iter().map(|b| b.len()).min().unwrap_or(0),
        None => a.batch_size,
    };
    let policy = eval::adaptable(model, &FineTuneConfig::default());
    let opts = EvalOptions {
        batch_size,
        rollouts,
        seed: a.seed,
        record: a.out.is_some(),
    };
    let (result, recordings) =
        eval::evaluate_with(env, models_dir, policy.as_ref(), &tasks, &buffers, opts)?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for r in &recordings {
            for (kind, rollout) in [("adapted", &r.adapted), ("unadapted", &r.unadapted)] {
                rollout.save(&recording_path(dir, env, r.task, kind))?;
            }
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        println!("task  adapted  unadapted   ({rollouts} rollout(s) per task)");
        for ((t, ad), un) in tasks
            .iter()
            .zip(&result.adapted_per_task)
            .zip(&result.unadapted_per_task)
        {
            println!("{t:>4}  {ad:>7.1}  {un:>9.1}");
        }
        println!("mean  {:>7.1}  {:>9.1}", result.adapted, result.unadapted);
        if let (Some(ad), Some(un)) = (result.adapted_success, result.unadapted_success) {
            println!("success rate: adapted {ad:.2}, unadapted {un:.2}");
            for ((t, a), u) in tasks
                .iter()
                .zip(&result.adapted_success_per_task)
                .zip(&result.unadapted_success_per_task)
            {
                println!("{t:>4}  {a:>7.2}  {u:>9.2}");
            }
        }
        if let Some(dir) = &a.out {
            println!("rollouts recorded in {}", dir.display());
        }
    }
    Ok(())
}
