//! The command layer of the `native` binary: the clap types of every subcommand and the
//! thin functions that run them on the library modules. Only this module uses clap, and
//! every command returns [`anyhow::Result`]; the library modules keep their own error types.
//!
//! One file per subcommand, each with its arguments (`*Args`) and its `run`:
//! [`env_info`], [`rollout`], [`replay`], [`bench_envs`], [`bench_agents`],
//! [`bench_metaworld`], [`collect`], [`data`], [`meta_train`], [`pearl_train`] (the two
//! share [`train_run::TrainRunArgs`]), [`eval`], [`export`], [`conformance`], [`finetune`],
//! [`fewshot`], [`report`], [`fewshot_generate`]. [`values`] holds the value parsers and the
//! clap value enums of library types.

pub mod bench_agents;
pub mod bench_envs;
pub mod bench_metaworld;
pub mod collect;
pub mod conformance;
pub mod data;
pub mod env_info;
pub mod eval;
pub mod export;
pub mod fewshot;
pub mod fewshot_generate;
pub mod finetune;
pub mod meta_train;
pub mod pearl_train;
pub mod replay;
pub mod report;
pub mod rollout;
pub mod train_run;
pub mod values;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

use crate::mujoco;

/// The exit statuses of every command, shown by `--help`.
const EXIT_STATUS: &str = "Exit status: 0 when the command did what it was asked; 1 for an \
error, said in one line on stderr that starts with `error:` (bad input, a missing file, a \
refused overwrite, a failed check such as --single-task-check or `report --check`); 2 for \
a command line that does not parse (an unknown flag, a missing or invalid value).";

/// The `native` command line.
#[derive(Parser)]
#[command(
    name = "native",
    about = "macaw: MACAW task families on MuJoCo",
    version,
    after_help = EXIT_STATUS
)]
pub struct Cli {
    /// Folder with half_cheetah.xml, ant.xml, walker2d.xml (default: $MACAW_MJCF_DIR or the
    /// repository's models/mjcf).
    #[arg(long, global = true)]
    pub models_dir: Option<PathBuf>,
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

impl Cli {
    /// The command line of this process; one that does not parse ends the process with
    /// clap's message and exit status 2 (`--help` and `--version` with status 0).
    pub fn from_env() -> Self {
        Self::parse()
    }

    /// Parses `args` (the program's name first) as the command line, or says why it does
    /// not parse (clap's message). The README's commands are checked with it.
    pub fn try_from_args<I, T>(args: I) -> Result<Self, String>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        Self::try_parse_from(args).map_err(|e| e.to_string())
    }
}

/// The subcommands.
#[derive(Subcommand)]
pub enum Command {
    /// Print each family's dimensions, timing, tasks and train/test split.
    EnvInfo(env_info::EnvInfoArgs),
    /// Record one episode (qpos/qvel per step, actions, rewards) to a JSON file.
    Rollout(rollout::RolloutArgs),
    /// Re-simulate a recorded rollout and print the largest deviation from the file.
    Replay(replay::ReplayArgs),
    /// Environment steps per second: bare physics, one environment, a batch over all cores.
    BenchEnvs(bench_envs::BenchEnvsArgs),
    /// Gradient updates per second of the collectors' agents (SAC, TD3) on the host and the
    /// tensor engine, at the collectors' sizes (2 x 256 hidden).
    BenchAgents(bench_agents::BenchAgentsArgs),
    /// What the Meta-World worker protocol costs: environment steps per second through the
    /// pool and in one Python process without it (needs scripts/setup-metaworld.sh).
    BenchMetaworld(bench_metaworld::BenchMetaworldArgs),
    /// Offline data: train SAC/TD3 agents and save their whole replay history per task.
    Collect(collect::CollectArgs),
    /// Inspect offline data files.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Meta-train MACAW (or a baseline/ablation) on offline data, evaluate in MuJoCo, export.
    MetaTrain(meta_train::MetaTrainArgs),
    /// Offline PEARL (the task-inference baseline) on the same offline data, evaluated with
    /// the same protocol.
    PearlTrain(pearl_train::PearlTrainArgs),
    /// Evaluate a model with the protocol (adapt on offline data, roll out), optionally
    /// recording rollouts for the demos.
    Eval(eval::EvalArgs),
    /// Export a run's last checkpoint as a model folder (model + one batch per test task).
    Export(export::ExportArgs),
    /// The core's cross-check: meta-gradient and adapted parameters of a model on a batch file.
    Conformance(conformance::ConformanceArgs),
    /// Online fine-tuning after offline adaptation (appendix D.4, Table 2).
    Finetune(finetune::FinetuneArgs),
    /// Few-shot classification with MAML (appendix C.1): weight-transform vs plain layers.
    Fewshot(fewshot::FewShotArgs),
    /// The README's results table from the run summaries under `results/` (printed, checked
    /// or rewritten, with one learning-curve figure per family).
    Report(report::ReportArgs),
    /// Write the generated glyph set in Omniglot's folder layout (a substitute, not Omniglot).
    FewshotGenerate(fewshot_generate::FewshotGenerateArgs),
}

/// Runs the command of `cli`.
pub fn run(cli: Cli) -> Result<()> {
    let models_dir = cli.models_dir.unwrap_or_else(mujoco::default_models_dir);
    let models_dir = models_dir.as_path();
    match &cli.command {
        Command::EnvInfo(a) => env_info::run(models_dir, a),
        Command::Rollout(a) => rollout::run(models_dir, a),
        Command::Replay(a) => replay::run(models_dir, a),
        Command::BenchEnvs(a) => bench_envs::run(models_dir, a),
        Command::BenchAgents(a) => bench_agents::run(a),
        Command::BenchMetaworld(a) => bench_metaworld::run(a),
        Command::Collect(a) => collect::run(models_dir, a),
        Command::Data(c) => data::run(models_dir, c),
        Command::MetaTrain(a) => meta_train::run(models_dir, a),
        Command::PearlTrain(a) => pearl_train::run(models_dir, a),
        Command::Eval(a) => eval::run(models_dir, a),
        Command::Export(a) => export::run(a),
        Command::Conformance(a) => conformance::run(a),
        Command::Finetune(a) => finetune::run(models_dir, a),
        Command::Fewshot(a) => fewshot::run(a),
        Command::Report(a) => report::run(a),
        Command::FewshotGenerate(a) => fewshot_generate::run(a),
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every argument of every subcommand (help and version aside) has a help text, so
    /// `--help` explains each flag.
    #[test]
    fn every_argument_has_help() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            let path = format!("{path} {}", cmd.get_name());
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" || id == "version" || arg.is_hide_set() {
                    continue;
                }
                let text = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
                if text.trim().is_empty() {
                    missing.push(format!("{path} --{id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &path, missing);
            }
        }
        let cmd = Cli::command();
        cmd.clone().debug_assert();
        let mut missing = Vec::new();
        walk(&cmd, "", &mut missing);
        assert!(missing.is_empty(), "arguments without help: {missing:#?}");
        // The walk reached the subcommands' own flags.
        let collect = cmd.find_subcommand("collect").expect("collect");
        assert!(collect.get_arguments().any(|a| a.get_id() == "env"));
    }

    /// The long flags of a subcommand in the order its help lists them.
    fn flags_in_help_order(sub: &str) -> Vec<String> {
        let mut cmd = Cli::command();
        cmd.build();
        let sub = cmd.find_subcommand(sub).expect("subcommand");
        let mut args: Vec<_> = sub
            .get_arguments()
            .filter(|a| !a.is_hide_set() && a.get_id() != "help")
            .collect();
        args.sort_by_key(|a| (a.get_display_order(), a.get_long().unwrap_or_default()));
        args.iter()
            .map(|a| a.get_long().unwrap_or_default().to_string())
            .collect()
    }

    /// `meta-train` and `pearl-train` list their shared run flags ([`super::train_run`])
    /// interleaved with their own, in the order their help always had.
    #[test]
    fn training_flags_keep_their_order() {
        let strings = |v: &[&str]| v.iter().map(|f| f.to_string()).collect::<Vec<_>>();
        assert_eq!(
            flags_in_help_order("meta-train"),
            strings(&[
                "env",
                "models-dir",
                "preset",
                "variant",
                "steps",
                "eval-every",
                "train-tasks",
                "test-tasks",
                "sparsity",
                "adapt-window",
                "config",
                "data",
                "run",
                "resume",
                "out",
                "no-collect",
                "data-preset",
                "backend",
                "seed",
                "engine",
                "peers",
                "nodes",
                "node",
                "coordinator",
                "node-address",
                "peer-timeout",
            ])
        );
        assert_eq!(
            flags_in_help_order("pearl-train"),
            strings(&[
                "env",
                "models-dir",
                "preset",
                "steps",
                "eval-every",
                "tasks-per-step",
                "train-tasks",
                "test-tasks",
                "config",
                "data",
                "run",
                "resume",
                "seed",
                "engine",
            ])
        );
    }

    /// `--env` lists the task families in the help of the commands that take one.
    #[test]
    fn env_flags_list_the_families() {
        let mut cmd = Cli::command();
        for sub in ["collect", "meta-train", "pearl-train", "rollout", "eval"] {
            let sub = cmd.find_subcommand_mut(sub).expect("subcommand");
            let help = sub.render_long_help().to_string();
            assert!(
                help.contains("cheetah-vel-ood") && help.contains("walker-params"),
                "{help}"
            );
        }
    }
}
