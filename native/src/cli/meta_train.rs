//! `native meta-train`: MACAW (or a baseline or ablation) meta-trained on offline data,
//! evaluated in MuJoCo and exported ([`crate::train`]).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use macaw_core::meta::Engine;

use super::train_run::TrainRunArgs;
use crate::train::{AdaptWindow, ScaleOut, TrainBackend, Variant};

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
    pub data_preset: crate::cli::collect::Preset,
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

/// `native meta-train`.
pub fn run(models_dir: &Path, a: &MetaTrainArgs) -> Result<()> {
    crate::train::command(models_dir, a)
}
