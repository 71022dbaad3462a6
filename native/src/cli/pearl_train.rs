//! `native pearl-train`: Offline PEARL, the task-inference baseline, on the same offline
//! data, evaluated with the same protocol.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;

use super::train_run::TrainRunArgs;
use crate::envs::EnvName;
use crate::pearl::train::{run as train, PearlTrainConfig};
use crate::train::{EvalRow, Preset};

/// Arguments of `native pearl-train` (the shared run arguments in [`TrainRunArgs`]; the
/// display orders interleave them with this command's own, see [`super::train_run`]).
#[derive(Args, Debug, Clone)]
#[command(
    mut_arg("steps", |a| a.help("Override the number of gradient steps (1 to 100,000,000)")),
    mut_arg("config", |a| a.help(
        "A JSON file with a whole PearlTrainConfig (a run's config.json) to start from; \
         flags given on the command line override it"
    )),
    mut_arg("data", |a| a.help(
        "Offline data folder, the same as meta-train's (default: `data`, or the --config \
         file's)"
    )),
    mut_arg("run", |a| a.help("Run folder (default: runs/<env>-pearl[-tasks<n>]-seed<seed>)")),
)]
pub struct PearlTrainArgs {
    /// The arguments `meta-train` has too.
    #[command(flatten)]
    pub common: TrainRunArgs,
    /// Override the tasks per step (the meta-batch).
    #[arg(long, display_order = 50)]
    pub tasks_per_step: Option<usize>,
    /// The learner's implementation: the host engine (both cores on each step; the default
    /// of a new run) or burn's autodiff (the reference it is tested against). The results
    /// differ in f32 rounding.
    #[arg(long, value_enum, display_order = 170)]
    pub engine: Option<crate::pearl::engine::PearlEngine>,
}

/// The configuration of a `pearl-train` command line: the `--config` file (or the preset's)
/// with every flag given on the command line on top; the family is the file's.
pub fn resolve(args: &PearlTrainArgs) -> Result<PearlTrainConfig> {
    let parse = |n: &str| n.parse::<EnvName>().map_err(|e| anyhow::anyhow!("{e}"));
    let asked_env = args.common.env.as_deref().map(parse).transpose()?;
    let mut config = match &args.common.config {
        Some(path) => {
            let mut config: PearlTrainConfig = serde_json::from_slice(
                &std::fs::read(path).with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("{} is not a PearlTrainConfig", path.display()))?;
            let file_env = config.env_name()?;
            args.common
                .apply_to_file(&mut config, path, asked_env, file_env, |p| {
                    PearlTrainConfig::new(file_env, p, PathBuf::new(), 0)
                })?;
            config
        }
        None => PearlTrainConfig::new(
            asked_env.unwrap_or(EnvName::CheetahVel),
            args.common.preset.unwrap_or(Preset::Default),
            args.common.data.clone().unwrap_or_else(|| "data".into()),
            args.common.seed.unwrap_or(0),
        ),
    };
    args.common.apply_schedule(&mut config);
    if let Some(t) = &args.common.train_tasks {
        config.train_tasks = t.clone();
        config.pearl.tasks_per_step = config.pearl.tasks_per_step.min(t.len());
    }
    if let Some(t) = &args.common.test_tasks {
        config.test_tasks = t.clone();
    }
    if let Some(t) = args.tasks_per_step {
        config.pearl.tasks_per_step = t;
    }
    if let Some(e) = args.engine {
        config.engine = e;
    }
    config.validate()?;
    Ok(config)
}

/// `native pearl-train`.
pub fn run(models_dir: &Path, args: &PearlTrainArgs) -> Result<()> {
    // As meta-train: freed arrays stay in the heap for reuse instead of each step's large
    // ones being mapped afresh and faulted in page by page (same numbers, less time).
    macaw_core::tune_allocator();
    let config = resolve(args)?;
    let run_dir = args
        .common
        .run
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(config.run_name()));
    let out = train(&config, &run_dir, models_dir, args.common.resume, false)?;
    let last = &out.last;
    println!(
        "step {}: mean test return with z inferred from {} transitions {:.1}, with z = 0 {:.1}{} ({} rollouts per task); run folder {}",
        out.learner.steps(),
        config.eval_batch,
        last.adapted,
        last.unadapted,
        EvalRow::new(out.learner.steps(), last).success_note(),
        config.final_rollouts,
        run_dir.display()
    );
    for (i, t) in config.test_tasks.iter().enumerate() {
        let (a, u) = (last.adapted_per_task[i], last.unadapted_per_task[i]);
        match (
            last.adapted_success_per_task.get(i),
            last.unadapted_success_per_task.get(i),
        ) {
            (Some(sa), Some(su)) => {
                println!("  task {t}: {a:.1} / {u:.1} (success {sa:.2} / {su:.2})")
            }
            _ => println!("  task {t}: {a:.1} / {u:.1}"),
        }
    }
    Ok(())
}
