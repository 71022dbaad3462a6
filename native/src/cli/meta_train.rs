//! `native meta-train`: MACAW (or a baseline or ablation) meta-trained on offline data,
//! evaluated in MuJoCo and exported ([`crate::train`]).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use macaw_core::meta::Engine;

use super::values::env_name_parser;
use crate::train::{AdaptWindow, Preset, ScaleOut, TrainBackend, Variant};

/// Arguments of `native meta-train`.
#[derive(Args, Debug, Clone)]
pub struct MetaTrainArgs {
    /// Task family (default: the --config file's, else cheetah-vel).
    #[arg(long, value_parser = env_name_parser())]
    pub env: Option<String>,
    /// Scale (default: `default`; with --config, given explicitly it replaces the file's
    /// step counts).
    #[arg(long, value_enum)]
    pub preset: Option<Preset>,
    /// Learner variant, baselines and ablations (default: `macaw`, or the --config file's).
    #[arg(long, value_enum)]
    pub variant: Option<Variant>,
    /// Override the number of meta-steps (1 to 100,000,000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override the evaluation interval.
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Only these training tasks (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub train_tasks: Option<Vec<usize>>,
    /// Only these test tasks (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub test_tasks: Option<Vec<usize>>,
    /// The task-sparsity ablation on Cheetah-Vel (appendix D.3): 20, 10, 5 or 3 training
    /// tasks, the others for testing.
    #[arg(long)]
    pub sparsity: Option<usize>,
    /// Adaptation data from a window of each buffer, the data-quality ablation:
    /// `first`, `middle` or `last`, optionally `:N` trajectories (default 500).
    #[arg(long)]
    pub adapt_window: Option<AdaptWindow>,
    /// A JSON file with a whole TrainConfig (a run's config.json) to start from; flags
    /// given on the command line override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Offline data folder (default: `data`, or the --config file's).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Run folder (default: runs/<env>-<variant>-seed<seed>).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Continue the run in the run folder from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Output folder: the final model and its batches (default: <run>/export; a folder
    /// that already holds a model.safetensors is refused).
    #[arg(long, alias = "export")]
    pub out: Option<PathBuf>,
    /// Stop with an error instead of collecting missing offline data first.
    #[arg(long)]
    pub no_collect: bool,
    /// Where meta-steps run: `cpu`, or `wgpu` for a GPU (a build with `--features wgpu`).
    /// A run may be resumed on the other backend; the results then differ in rounding.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: TrainBackend,
    /// Seed of initialisation, sampling and evaluation (default: 0, or the --config file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// On the CPU in one process: `host` (the fastest) or `tensor` (burn's autodiff, what
    /// --peers, --nodes and --backend wgpu compute with). The two differ in f32 rounding.
    #[arg(long, value_enum, default_value = "host")]
    pub engine: EngineArg,
    /// Data-parallel meta-training: this many peers (threads) in this process split each
    /// meta-step's tasks, the tensor engine computes each share and burn-collective sums the
    /// meta-gradient (a build with `--features collective`; README, "Past one machine").
    #[arg(long, default_value_t = 1)]
    pub peers: usize,
    /// Processes of a data-parallel run, on one machine or several, each with `--peers`
    /// peers and the same configuration and data.
    #[arg(long, default_value_t = 1)]
    pub nodes: u32,
    /// This process's number in 0..--nodes. Node 0 serves the coordinator and alone writes
    /// the run folder; the other nodes write nothing.
    #[arg(long, default_value_t = 0)]
    pub node: u32,
    /// With --nodes: HOST:PORT of the coordinator, served by node 0, the same on every node.
    #[arg(long)]
    pub coordinator: Option<String>,
    /// With --nodes: HOST:PORT at which the other nodes reach this node.
    #[arg(long)]
    pub node_address: Option<String>,
    /// Seconds a peer waits for the others (a meta-step, node 0's evaluations) before the
    /// run stops (1 to 86,400).
    #[arg(long, default_value_t = 300)]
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
