//! `native meta-train`: MACAW (or a baseline or ablation) meta-trained on offline data,
//! evaluated in MuJoCo and exported ([`crate::train`]).
//!
//! How the flags and `--config FILE` make one [`TrainConfig`] ([`resolve`]): with
//! `--config FILE` the file is the starting point and every flag given on the command line
//! overrides it: `--seed`, `--data`, `--preset` (its step counts), `--variant` (the variant
//! and the MACAW settings it implies, when it differs from the file's), `--steps`,
//! `--eval-every`, the task flags. The family is the file's; an `--env` that names another
//! one is an error. Missing data is collected first ([`collect_missing`]) unless
//! `--no-collect`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use macaw_core::meta::Engine;

use super::collect::collect_command;
use super::collect::{CollectArgs, Preset as CollectPreset};
use super::train_run::TrainRunArgs;
use crate::envs::EnvName;
use crate::train::{
    self, sparse_split, AdaptWindow, Preset, ScaleOut, TrainBackend, TrainConfig, Variant,
};

/// Arguments of `native meta-train` (the shared run arguments in [`TrainRunArgs`]; the
/// display orders interleave them with this command's own, see [`super::train_run`]).
#[derive(Args, Debug, Clone)]
#[command(
    mut_arg("steps", |a| a.help("Override the number of meta-steps (1 to 100,000,000)")),
    mut_arg("config", |a| a.help(
        "A JSON file with a whole TrainConfig (a run's config.json) to start from; flags \
         given on the command line override it"
    )),
    mut_arg("run", |a| a.help("Run folder (default: runs/<env>-<variant>-seed<seed>)")),
)]
pub struct MetaTrainArgs {
    /// The arguments `pearl-train` has too.
    #[command(flatten)]
    pub common: TrainRunArgs,
    /// Learner variant, baselines and ablations (default: `macaw`, or the --config file's).
    #[arg(long, value_enum, display_order = 20)]
    pub variant: Option<Variant>,
    /// The task-sparsity ablation on Cheetah-Vel (appendix D.3): 20, 10, 5 or 3 training
    /// tasks, the others for testing.
    #[arg(long, display_order = 80)]
    pub sparsity: Option<usize>,
    /// Adaptation data from a window of each buffer, the data-quality ablation:
    /// `first`, `middle` or `last`, optionally `:N` trajectories (default 500).
    #[arg(long, display_order = 85)]
    pub adapt_window: Option<AdaptWindow>,
    /// Output folder: the final model and its batches (default: `<run>/export`; a folder
    /// that already holds a model.safetensors is refused).
    #[arg(long, alias = "export", display_order = 130)]
    pub out: Option<PathBuf>,
    /// Stop with an error instead of collecting missing offline data first.
    #[arg(long, display_order = 140)]
    pub no_collect: bool,
    /// The data to train on: missing tasks are collected with `collect --preset <PRESET>`;
    /// without --data, `competent` and `paper` data live in `data/<preset>/`, apart from the
    /// default data in `data/`.
    #[arg(long, value_enum, default_value = "default", display_order = 145)]
    pub data_preset: CollectPreset,
    /// Where meta-steps run: `cpu`, or `wgpu` for a GPU (a build with `--features wgpu`).
    /// A run may be resumed on the other backend; the results then differ in rounding.
    #[arg(long, value_enum, default_value = "cpu", display_order = 150)]
    pub backend: TrainBackend,
    /// On the CPU in one process: `host` (the fastest) or `tensor` (burn's autodiff, what
    /// --peers, --nodes and --backend wgpu compute with). The two differ in f32 rounding.
    #[arg(long, value_enum, default_value = "host", display_order = 170)]
    pub engine: EngineArg,
    /// Data-parallel meta-training: this many peers (threads) in this process split each
    /// meta-step's tasks, the tensor engine computes each share and burn-collective sums the
    /// meta-gradient (a build with `--features collective`; README, "Past one machine").
    #[arg(long, default_value_t = 1, display_order = 180)]
    pub peers: usize,
    /// Processes of a data-parallel run, on one machine or several, each with `--peers`
    /// peers and the same configuration and data.
    #[arg(long, default_value_t = 1, display_order = 190)]
    pub nodes: u32,
    /// This process's number in 0..--nodes. Node 0 serves the coordinator and alone writes
    /// the run folder; the other nodes write nothing.
    #[arg(long, default_value_t = 0, display_order = 200)]
    pub node: u32,
    /// With --nodes: HOST:PORT of the coordinator, served by node 0, the same on every node.
    #[arg(long, display_order = 210)]
    pub coordinator: Option<String>,
    /// With --nodes: HOST:PORT at which the other nodes reach this node.
    #[arg(long, display_order = 220)]
    pub node_address: Option<String>,
    /// Seconds a peer waits for the others (a meta-step, node 0's evaluations) before the
    /// run stops (1 to 86,400).
    #[arg(long, default_value_t = 300, display_order = 230)]
    pub peer_timeout: u64,
}

impl MetaTrainArgs {
    /// The peers and nodes these flags ask for.
    pub fn scale_out(&self) -> Result<ScaleOut> {
        if !(1..=86_400).contains(&self.peer_timeout) {
            bail!(
                "--peer-timeout must be in 1..=86400 seconds, got {}",
                self.peer_timeout
            );
        }
        Ok(ScaleOut {
            peers: self.peers,
            nodes: self.nodes,
            node: self.node,
            coordinator: self.coordinator.clone(),
            node_address: self.node_address.clone(),
            timeout: std::time::Duration::from_secs(self.peer_timeout),
        })
    }
}

/// Which implementation computes a single process's meta-steps on the CPU.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum EngineArg {
    /// The host engine (`macaw_core::host`): the fastest on one machine.
    #[default]
    Host,
    /// The tensor engine: burn's autodiff, what `--peers`, `--nodes` and `--backend wgpu`
    /// compute with.
    Tensor,
}

impl From<EngineArg> for Engine {
    fn from(e: EngineArg) -> Self {
        match e {
            EngineArg::Host => Engine::Host,
            EngineArg::Tensor => Engine::Tensor,
        }
    }
}

/// The family `meta-train` uses without `--env` and without a config file.
pub const DEFAULT_ENV: EnvName = EnvName::CheetahVel;

fn parse_env(name: &str) -> Result<EnvName> {
    name.parse::<EnvName>().map_err(|e| anyhow::anyhow!("{e}"))
}

/// The configuration of a `meta-train` command line, validated.
pub fn resolve(args: &MetaTrainArgs) -> Result<TrainConfig> {
    let asked_env = args.common.env.as_deref().map(parse_env).transpose()?;
    let mut config = match &args.common.config {
        Some(path) => {
            let mut config = train::read_config_file(path)?;
            let file_env = config.env_name()?;
            let variant = config.variant;
            args.common
                .apply_to_file(&mut config, path, asked_env, file_env, |p| {
                    TrainConfig::new(file_env, p, variant, PathBuf::new(), 0)
                })?;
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
    args.common.apply_schedule(&mut config);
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

/// `native meta-train`.
pub fn run(models_dir: &Path, args: &MetaTrainArgs) -> Result<()> {
    macaw_core::tune_allocator();
    let config = resolve(args)?;
    let scale = args.scale_out()?;
    scale.validate(config.macaw.outer.tasks_per_step)?;
    let missing = train::missing_tasks(&config)?;
    if !missing.is_empty() && scale.nodes > 1 {
        bail!(
            "{} task files of {} are missing in {}: with --nodes every node needs the whole \
             data folder before the run (collect it first, README \"Past one machine\")",
            missing.len(),
            config.env,
            config.data_dir.display()
        );
    }
    if !missing.is_empty() && !args.no_collect {
        collect_missing(models_dir, &config, &missing, args.data_preset)?;
    }
    let run_dir = args
        .common
        .run
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(config.run_name()));
    // Only node 0 exports; its export folder is checked before the run.
    let export_dir = scale
        .is_leader()
        .then(|| train::export_dir(args.out.as_deref(), &run_dir))
        .transpose()?;
    let outcome = train::run_scaled(
        &config,
        &run_dir,
        models_dir,
        args.common.resume,
        !scale.is_leader(),
        args.backend,
        args.engine.into(),
        &scale,
    )?;
    let Some(export_dir) = export_dir else {
        train::peers::print_line(&format!(
            "node {} of {}: {} meta-steps done; node 0 wrote the run folder and the model",
            scale.node, scale.nodes, config.steps
        ));
        return Ok(());
    };
    train::export(&outcome.model, &config, &export_dir, config.seed)?;
    if let Some(last) = outcome.evals.last() {
        train::peers::print_line(&format!(
            "step {}: mean test return adapted {:.1}, unadapted {:.1}{}; run folder {}, model in {}",
            last.step,
            last.adapted,
            last.unadapted,
            last.success_note(),
            run_dir.display(),
            export_dir.display()
        ));
    }
    Ok(())
}
