//! How `meta-train`'s flags ([`MetaTrainArgs`], from the command layer) and `--config FILE`
//! make one [`TrainConfig`], which data is missing and how it is collected, and where the
//! model is exported.
//!
//! With `--config FILE` the file is the starting point and every flag given on the command
//! line overrides it: `--seed`, `--data`, `--preset` (its step counts), `--variant` (the
//! variant and the MACAW settings it implies, when it differs from the file's), `--steps`,
//! `--eval-every`, the task flags. The family is the file's; an `--env` that names another
//! one is an error.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::{sparse_split, Preset, TrainConfig, Variant};
use crate::cli::collect::{CollectArgs, Preset as CollectPreset};
use crate::cli::meta_train::MetaTrainArgs;
use crate::data::commands::collect_command;
use crate::data::format::task_path;
use crate::envs::EnvName;

/// The family `meta-train` uses without `--env` and without a config file.
pub const DEFAULT_ENV: EnvName = EnvName::CheetahVel;

fn parse_env(name: &str) -> Result<EnvName> {
    name.parse::<EnvName>().map_err(|e| anyhow::anyhow!("{e}"))
}

/// Reads a `config.json` (a whole [`TrainConfig`]; unknown keys are errors).
pub fn read_config_file(path: &Path) -> Result<TrainConfig> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a TrainConfig", path.display()))
}

/// The configuration of a `meta-train` command line, validated.
pub fn resolve(args: &MetaTrainArgs) -> Result<TrainConfig> {
    let asked_env = args.common.env.as_deref().map(parse_env).transpose()?;
    let mut config = match &args.common.config {
        Some(path) => {
            let mut config = read_config_file(path)?;
            let file_env = config.env_name()?;
            if let Some(e) = asked_env.filter(|&e| e != file_env) {
                bail!(
                    "--env {e} disagrees with {}, whose env is {file_env}: leave out --env or edit the file",
                    path.display()
                );
            }
            if let Some(preset) = args.common.preset {
                let p = TrainConfig::new(file_env, preset, config.variant, PathBuf::new(), 0);
                config.steps = p.steps;
                config.eval_every = p.eval_every;
                config.checkpoint_every = p.checkpoint_every;
                config.log_every = p.log_every;
            }
            if let Some(variant) = args.variant.filter(|&v| v != config.variant) {
                let v = TrainConfig::new(file_env, Preset::Default, variant, PathBuf::new(), 0)
                    .with_tasks(config.train_tasks.clone(), config.test_tasks.clone());
                eprintln!(
                    "--variant replaces the MACAW settings of {} with those of the variant",
                    path.display()
                );
                config.variant = variant;
                config.macaw = v.macaw;
                config.fine_tune = v.fine_tune;
            }
            if let Some(d) = &args.common.data {
                config.data_dir = d.clone();
            }
            if let Some(s) = args.common.seed {
                config.seed = s;
            }
            config
        }
        None => TrainConfig::new(
            asked_env.unwrap_or(DEFAULT_ENV),
            args.common.preset.unwrap_or(Preset::Default),
            args.variant.unwrap_or(Variant::Macaw),
            args.common
                .data
                .clone()
                .unwrap_or_else(|| default_data_dir(args.data_preset)),
            args.common.seed.unwrap_or(0),
        ),
    };
    let env = config.env_name()?;
    if let Some(s) = args.common.steps {
        config.steps = s;
    }
    if let Some(e) = args.common.eval_every {
        config.eval_every = e;
    }
    if let Some(t) = &args.common.train_tasks {
        config.train_tasks = t.clone();
    }
    if let Some(t) = &args.common.test_tasks {
        config.test_tasks = t.clone();
    }
    if args.common.train_tasks.is_some() || args.common.test_tasks.is_some() {
        let (train, test) = (config.train_tasks.clone(), config.test_tasks.clone());
        config = config.with_tasks(train, test);
    }
    if let Some(n) = args.sparsity {
        if !matches!(env, EnvName::CheetahVel) {
            bail!("--sparsity is the Cheetah-Vel ablation; use --train-tasks for {env}");
        }
        let (train, test) = sparse_split(n)?;
        config = config.with_tasks(train, test);
    }
    if let Some(w) = args.adapt_window {
        config.adaptation_window = Some(w);
    }
    config.validate()?;
    Ok(config)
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

/// Where `meta-train` looks for data of `preset` without `--data`: `data/` for the default
/// budget, `data/<preset>/` for the others.
pub fn default_data_dir(preset: CollectPreset) -> PathBuf {
    match preset {
        CollectPreset::Default => "data".into(),
        CollectPreset::Competent => "data/competent".into(),
        CollectPreset::Paper => "data/paper".into(),
    }
}

/// Collects the data of `missing` with the budget of `preset` (`collect --env <data env>
/// --preset <preset> --tasks <missing> --out <data> --seed <seed> --resume`): existing files
/// are kept, so only the missing tasks are collected.
pub fn collect_missing(
    models_dir: &Path,
    config: &TrainConfig,
    missing: &[usize],
    preset: CollectPreset,
) -> Result<()> {
    let env = config.env_name()?;
    let budget = match preset {
        CollectPreset::Default => "the default budget",
        CollectPreset::Competent => "collect --preset competent",
        CollectPreset::Paper => "collect --preset paper",
    };
    eprintln!(
        "no offline data for {} of the tasks in {} ({}): collecting them first ({budget})",
        missing.len(),
        config.data_dir.display(),
        missing
            .iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join(",")
    );
    let mut args = CollectArgs::new(env.data_env(), config.data_dir.clone());
    args.tasks = Some(missing.to_vec());
    args.seed = config.seed;
    args.resume = true;
    args.preset = preset;
    collect_command(models_dir, &args)?;
    Ok(())
}

/// Where a run exports: `<run>/export/` (never a tracked folder such as `models/<env>/`), or
/// the `--out` folder, which must not hold a model already.
pub fn export_dir(args: &MetaTrainArgs, run_dir: &Path) -> Result<PathBuf> {
    match &args.out {
        None => Ok(super::default_export_dir(run_dir)),
        Some(dir) => {
            let model = dir.join("model.safetensors");
            if model.exists() && dir != &super::default_export_dir(run_dir) {
                bail!(
                    "{} already exists: choose another --out (or replace it on purpose with \
                     `native export --run {} --out {} --force`)",
                    model.display(),
                    run_dir.display(),
                    dir.display()
                );
            }
            Ok(dir.clone())
        }
    }
}
