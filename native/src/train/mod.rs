//! `native meta-train`: MACAW meta-training on a task family's offline buffers, with periodic
//! evaluation in MuJoCo, atomic checkpoints and `--resume`, a run folder (resolved config,
//! metrics CSV, PNG learning curves) and the export of the final model with one adaptation
//! batch per test task for the demos.
//!
//! A run folder holds `config.json`, `steps.csv` (losses per logged step), `eval.csv`
//! (returns per evaluation), `checkpoint.safetensors` (model + Adam state),
//! `losses.png` and `returns.png`. Every meta-step draws its task minibatch from a generator
//! seeded by (seed, step), so a resumed run repeats exactly what the uninterrupted run does.
//!
//! What survives a kill at any instant: the CSVs and plots are written before the checkpoint
//! (each file atomically), so the logs always reach at least the checkpoint's step, and a
//! resume drops the rows after it and logs them again: the logs then equal an uninterrupted
//! run's row for row (`seconds` is wall-clock time, summed over the processes of the run).
//! A checkpoint is only written when every parameter and Adam moment is finite; on resume it
//! must pass its checksum and match `config.json` (configuration, sizes, steps). The folder's
//! lock file `lock` keeps a second writer out; temporary files of killed writers are removed.

pub mod cli_config;
pub mod eval;
pub mod finetune;
pub mod learner;
pub mod peers;
pub mod tools;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use macaw_core::baseline::FineTuneConfig;
use macaw_core::batch::{sample_meta_batch_split, TaskBuffer};
use macaw_core::meta::Engine;
use macaw_core::{model_file, Cpu, MacawConfig, MacawModel};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::cli::meta_train::MetaTrainArgs;
use crate::data::durable::{self, DirLock};
use crate::data::format::{read_task_file, task_path, write_atomic, TaskData, Window};
use crate::envs::EnvName;
use crate::plot::{line_chart, Series};
use learner::Learner;
pub use peers::ScaleOut;

/// Scale of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Fits this 2-core machine: standard configuration, fewer steps.
    Default,
    /// The paper's scale: 1,000,000 steps, checkpoints every 10,000.
    Paper,
    /// A few steps, to check that everything runs.
    Smoke,
}

/// Which learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// MACAW as in the paper.
    Macaw,
    /// Meta-behaviour cloning: maximum likelihood in both loops.
    MetaBc,
    /// MACAW with plain layers instead of weight transforms.
    NoWt,
    /// MACAW without the advantage head.
    NoAdvHead,
    /// MACAW with the first-order meta-gradient.
    FirstOrder,
    /// The multi-task baseline with fine-tuning (MT+FT, the paper's Table 4).
    MtFt,
}

/// Which part of each buffer adaptation data comes from (the data-quality ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WindowPart {
    /// The first trajectories (the agent's early, poor behaviour).
    First,
    /// The trajectories around the middle.
    Middle,
    /// The last trajectories (the agent's best behaviour).
    Last,
}

/// Adaptation data (the inner loop in training and the batch at evaluation) from a window of
/// consecutive trajectories of each buffer; the outer loop keeps the whole buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptWindow {
    /// Where.
    pub part: WindowPart,
    /// How many trajectories (500 in the paper, whose buffers hold about 12,500).
    pub trajectories: usize,
}

impl AdaptWindow {
    /// The window as the data module cuts it.
    pub fn window(&self) -> Window {
        match self.part {
            WindowPart::First => Window::First(self.trajectories),
            WindowPart::Middle => Window::Middle(self.trajectories),
            WindowPart::Last => Window::Last(self.trajectories),
        }
    }
}

impl std::str::FromStr for AdaptWindow {
    type Err = String;
    /// `first`, `middle` or `last`, optionally with a trajectory count: `last:500`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (part, n) = s.split_once(':').unwrap_or((s, "500"));
        let part = [
            ("first", WindowPart::First),
            ("middle", WindowPart::Middle),
            ("last", WindowPart::Last),
        ]
        .into_iter()
        .find(|(name, _)| name.eq_ignore_ascii_case(part))
        .map(|(_, p)| p)
        .ok_or_else(|| format!("`{part}` is not first, middle or last"))?;
        let trajectories = n
            .parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("`{n}` is not a positive number of trajectories"))?;
        Ok(Self { part, trajectories })
    }
}

/// The task-sparsity ablation's splits of Cheetah-Vel (appendix D.3): `n` = 20, 10, 5 or 3
/// training tasks (even indices; then every 4th; every 8th; 0, 16, 32), every other task
/// for testing.
pub fn sparse_split(n: usize) -> Result<(Vec<usize>, Vec<usize>)> {
    let stride = match n {
        20 => 2,
        10 => 4,
        5 => 8,
        3 => 16,
        _ => bail!("task sparsity takes 20, 10, 5 or 3 training tasks, not {n}"),
    };
    let (train, test): (Vec<usize>, Vec<usize>) = (0..40).partition(|i| i % stride == 0);
    Ok((train, test))
}

/// Where meta-steps run. Evaluation, export and data collection always run on the CPU.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TrainBackend {
    /// The CPU: the host engine of `macaw_core::host` (two threads).
    #[default]
    Cpu,
    /// A GPU through burn-wgpu (Vulkan, Metal or DX12): burn's implementation of the
    /// meta-step. Needs a build with `--features wgpu`.
    Wgpu,
}

/// Everything a run needs; written to the run folder as `config.json`. Unknown keys are
/// errors (a misspelt key would otherwise be ignored silently).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Task family.
    pub env: String,
    /// Learner variant.
    pub variant: Variant,
    /// MACAW configuration.
    pub macaw: MacawConfig,
    /// Meta-training steps.
    pub steps: u64,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Log losses every this many steps.
    pub log_every: u64,
    /// Folder with the offline data (`<data>/<env>/task-<k>.safetensors`).
    pub data_dir: PathBuf,
    /// Training tasks (default: the family's training split).
    pub train_tasks: Vec<usize>,
    /// Test tasks (default: the family's test split).
    pub test_tasks: Vec<usize>,
    /// Seed of initialisation, sampling and evaluation.
    pub seed: u64,
    /// Adaptation data from a window of each buffer (none: the whole buffer).
    #[serde(default)]
    pub adaptation_window: Option<AdaptWindow>,
    /// Fine-tuning of the multi-task baseline at evaluation (Table 4).
    #[serde(default)]
    pub fine_tune: FineTuneConfig,
}

impl TrainConfig {
    /// When this run writes its log rows.
    pub fn log_cadence(&self) -> LogCadence {
        LogCadence {
            log_every: self.log_every,
            eval_every: self.eval_every,
            steps: self.steps,
        }
    }

    /// The configuration of a preset and variant.
    pub fn new(
        env: EnvName,
        preset: Preset,
        variant: Variant,
        data_dir: PathBuf,
        seed: u64,
    ) -> Self {
        let mut macaw = match variant {
            Variant::MetaBc => MacawConfig::meta_bc(),
            Variant::MtFt => MacawConfig::multitask(),
            _ => MacawConfig::default(),
        };
        match variant {
            Variant::NoWt => macaw.net.layer_kind = macaw_core::LayerKind::Plain,
            Variant::NoAdvHead => macaw.net.advantage_head = false,
            Variant::FirstOrder => macaw.outer.meta_gradient = macaw_core::MetaGradient::FirstOrder,
            // Table 4's footnote: 1e-5 for the Walker's value function, for stability.
            Variant::MtFt if env == EnvName::WalkerParams => macaw.outer.value_lr = 1e-5,
            Variant::Macaw | Variant::MetaBc | Variant::MtFt => {}
        }
        let mut fine_tune = FineTuneConfig::default();
        if env == EnvName::MetaWorldMl45 {
            metaworld_config(variant, &mut macaw, &mut fine_tune);
        }
        let (steps, eval_every, checkpoint_every, log_every) = match preset {
            Preset::Default => (10_000, 1_000, 1_000, 50),
            Preset::Paper => (1_000_000, 10_000, 10_000, 100),
            Preset::Smoke => (4, 2, 2, 1),
        };
        let split = env.split();
        // Cheetah-Dir has two tasks: a meta-batch cannot hold more tasks than there are.
        macaw.outer.tasks_per_step = macaw.outer.tasks_per_step.min(split.train.len());
        Self {
            env: env.as_str().into(),
            variant,
            macaw,
            steps,
            eval_every,
            checkpoint_every,
            log_every,
            data_dir,
            train_tasks: split.train.clone(),
            test_tasks: split.test.clone(),
            seed,
            adaptation_window: None,
            fine_tune,
        }
    }

    /// Uses only `train` for training and `test` for testing, with at most as many tasks per
    /// meta-step as there are training tasks.
    pub fn with_tasks(mut self, train: Vec<usize>, test: Vec<usize>) -> Self {
        let per_step = &mut self.macaw.outer.tasks_per_step;
        *per_step = (*per_step).min(train.len().max(1));
        self.train_tasks = train;
        self.test_tasks = test;
        self
    }

    /// The name of the run folder under `runs/`: `<env>-<variant>[-tasks<n>][-adapt-<part><n>]-seed<s>`.
    pub fn run_name(&self) -> String {
        let variant = serde_json::to_value(self.variant)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default();
        let mut name = format!("{}-{variant}", self.env);
        if let Ok(env) = self.env_name() {
            if self.train_tasks != env.split().train {
                name += &format!("-tasks{}", self.train_tasks.len());
            }
        }
        if let Some(w) = self.adaptation_window {
            let part = serde_json::to_value(w.part)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default();
            name += &format!("-adapt-{part}{}", w.trajectories);
        }
        name + &format!("-seed{}", self.seed)
    }

    /// The family.
    pub fn env_name(&self) -> Result<EnvName> {
        self.env
            .parse::<EnvName>()
            .map_err(|e| anyhow::anyhow!("{e}"))
    }

    /// Checks what would otherwise fail later.
    pub fn validate(&self) -> Result<()> {
        self.macaw.validate()?;
        let env = self.env_name()?;
        crate::limits::count("steps", self.steps, crate::limits::MAX_TRAIN_STEPS)?;
        if self.eval_every == 0 || self.checkpoint_every == 0 || self.log_every == 0 {
            bail!("eval_every, checkpoint_every and log_every must be positive");
        }
        let max_batch = crate::limits::MAX_BATCH;
        for (name, n) in [
            ("macaw.inner.batch_size", self.macaw.inner.batch_size),
            ("macaw.outer.batch_size", self.macaw.outer.batch_size),
        ] {
            crate::limits::count_usize(name, n, max_batch)?;
        }
        for &t in self.train_tasks.iter().chain(&self.test_tasks) {
            env.check_task(t)?;
        }
        if self.train_tasks.is_empty() || self.test_tasks.is_empty() {
            bail!("a run needs at least one training task and one test task");
        }
        if self.variant == Variant::MtFt && self.macaw.net.advantage_head {
            bail!("the multi-task baseline has no advantage head (use its preset config)");
        }
        if self.train_tasks.len() < self.macaw.outer.tasks_per_step {
            bail!(
                "{} training tasks but {} tasks per meta-step",
                self.train_tasks.len(),
                self.macaw.outer.tasks_per_step
            );
        }
        Ok(())
    }
}

/// The Meta-World column of the paper's Tables 4 and 5: MACAW with 3 x 300 networks, 10 tasks
/// per step, advantage coefficient 1e-3, outer value learning rate 1e-6 and inner step sizes
/// starting at 1e-2 (policy) and 1e-4 (value); MT+FT with 3 x 300 networks and value learning
/// rates 1e-6 in training and fine-tuning.
fn metaworld_config(variant: Variant, macaw: &mut MacawConfig, fine_tune: &mut FineTuneConfig) {
    macaw.net.hidden = vec![300; 3];
    macaw.outer.value_lr = 1e-6;
    if variant == Variant::MtFt {
        fine_tune.value_lr = 1e-6;
    } else {
        macaw.outer.tasks_per_step = 10;
        macaw.loss.adv_coef_init = 1e-3;
        macaw.inner.policy_step_size_init = Some(1e-2);
        macaw.inner.value_step_size_init = Some(1e-4);
    }
}

/// One logged meta-step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    /// Meta-step.
    pub step: u64,
    /// Inner value loss before adaptation.
    pub value_inner: f64,
    /// Inner policy loss before adaptation.
    pub policy_inner: f64,
    /// Outer value loss.
    pub value_outer: f64,
    /// Outer policy loss.
    pub policy_outer: f64,
    /// Wall-clock seconds of training since the run started, summed over its processes (a
    /// resumed run continues from the last row it keeps). The only column that differs
    /// between a resumed and an uninterrupted run.
    pub seconds: f64,
}

/// One evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Meta-step.
    pub step: u64,
    /// Mean adapted return over test tasks.
    pub adapted: f64,
    /// Mean unadapted return over test tasks.
    pub unadapted: f64,
    /// Meta-World: adapted success rate over test tasks (empty for the MuJoCo families).
    #[serde(default)]
    pub adapted_success: Option<f64>,
    /// Meta-World: unadapted success rate over test tasks.
    #[serde(default)]
    pub unadapted_success: Option<f64>,
}

impl EvalRow {
    /// The row of an evaluation at `step`.
    pub fn new(step: u64, r: &eval::EvalResult) -> Self {
        EvalRow {
            step,
            adapted: r.adapted,
            unadapted: r.unadapted,
            adapted_success: r.adapted_success,
            unadapted_success: r.unadapted_success,
        }
    }

    /// `" (success rate adapted a, unadapted u)"` on Meta-World, empty otherwise.
    pub fn success_note(&self) -> String {
        match (self.adapted_success, self.unadapted_success) {
            (Some(a), Some(u)) => format!(" (success rate adapted {a:.2}, unadapted {u:.2})"),
            _ => String::new(),
        }
    }
}

/// Reads the rows written by [`write_rows`] (none when the file does not exist).
pub fn read_rows<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    r.deserialize()
        .collect::<Result<_, _>>()
        .with_context(|| format!("parsing {}", path.display()))
}

/// Writes rows as CSV with a header, atomically (temporary file, then rename).
pub fn write_rows<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    write_atomic(path, &w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?)?;
    Ok(())
}

/// Loads the data of `tasks`, with a message that says how to make missing data.
pub fn load_task_data(data_dir: &Path, env: EnvName, tasks: &[usize]) -> Result<Vec<TaskData>> {
    tasks
        .iter()
        .map(|&t| {
            let path = task_path(data_dir, env, t);
            if !path.exists() {
                bail!(
                    "no offline data for {env} task {t} at {}: collect it with `cargo run -p native --release -- collect --env {env}`",
                    path.display()
                );
            }
            Ok(read_task_file(&path, env, t)?)
        })
        .collect()
}

/// Loads the buffers of `tasks`, with a message that says how to make missing data.
pub fn load_buffers(data_dir: &Path, env: EnvName, tasks: &[usize]) -> Result<Vec<TaskBuffer>> {
    Ok(load_task_data(data_dir, env, tasks)?
        .into_iter()
        .map(|d| d.buffer)
        .collect())
}

/// The whole buffers of `tasks` and the adaptation buffers (the window of each, or the
/// whole buffer).
pub fn load_split_buffers(
    config: &TrainConfig,
    tasks: &[usize],
) -> Result<(Vec<TaskBuffer>, Vec<TaskBuffer>)> {
    let env = config.env_name()?;
    let data = load_task_data(&config.data_dir, env, tasks)?;
    let adapt = data
        .iter()
        .zip(tasks)
        .map(|(d, t)| {
            let b = match config.adaptation_window {
                Some(w) => d.window(w.window()),
                None => d.buffer.clone(),
            };
            anyhow::ensure!(
                !b.is_empty(),
                "the adaptation window of task {t} holds no transitions"
            );
            Ok(b)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((data.into_iter().map(|d| d.buffer).collect(), adapt))
}

/// A fresh model for a run: a MACAW model, or for the multi-task baseline one whose
/// observations carry a one-hot index of the training tasks.
pub fn initial_model(config: &TrainConfig) -> Result<MacawModel<Cpu>> {
    let env = config.env_name()?;
    let one_hot = if config.variant == Variant::MtFt {
        config.train_tasks.len()
    } else {
        0
    };
    let mut model = MacawModel::<Cpu>::init(
        env.as_str(),
        env.obs_dim() + one_hot,
        env.act_dim(),
        config.macaw.clone(),
        config.seed,
        &Default::default(),
    )?;
    model.info.task_one_hot = one_hot;
    model.info.test_tasks = Some(config.test_tasks.clone());
    Ok(model)
}

/// A finished (or resumed and finished) run.
#[derive(Clone, Debug)]
pub struct RunOutcome {
    /// The trained model.
    pub model: MacawModel<Cpu>,
    /// Every evaluation.
    pub evals: Vec<EvalRow>,
}

/// Runs (or resumes) meta-training in `run_dir` on the CPU.
pub fn run(
    config: &TrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
) -> Result<RunOutcome> {
    run_on::<Cpu>(config, run_dir, models_dir, resume, quiet, Engine::Host)
}

/// Runs (or resumes) meta-training in `run_dir` with meta-steps on `backend`. The GPU
/// backend stops with a clear error when this build lacks it or no adapter exists.
pub fn run_with_backend(
    config: &TrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
    backend: TrainBackend,
) -> Result<RunOutcome> {
    let single = ScaleOut::default();
    run_scaled(
        config,
        run_dir,
        models_dir,
        resume,
        quiet,
        backend,
        Engine::Host,
        &single,
    )
}

/// [`run_with_backend`] with `engine` for a single process on the CPU (a GPU always runs
/// the tensor engine), spread over the peers and nodes of `scale` ([`peers`]): the
/// meta-gradient then comes from the tensor engine on `backend`, and only node 0 writes
/// `run_dir` (the outcome of the other nodes has no evaluations).
#[allow(clippy::too_many_arguments)]
pub fn run_scaled(
    config: &TrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
    backend: TrainBackend,
    engine: Engine,
    scale: &ScaleOut,
) -> Result<RunOutcome> {
    match backend {
        TrainBackend::Cpu => {
            run_core::<Cpu>(config, run_dir, models_dir, resume, quiet, engine, scale)
        }
        #[cfg(feature = "wgpu")]
        TrainBackend::Wgpu => {
            let adapter = macaw_core::gpu::adapter()?;
            if !quiet {
                eprintln!("meta-steps on the GPU: {adapter}");
            }
            run_core::<macaw_core::gpu::Gpu>(
                config,
                run_dir,
                models_dir,
                resume,
                quiet,
                Engine::Tensor,
                scale,
            )
        }
        #[cfg(not(feature = "wgpu"))]
        TrainBackend::Wgpu => bail!(
            "this build has no GPU backend: build with `cargo run -p native --release \
             --features wgpu -- meta-train --backend wgpu ...`"
        ),
    }
}

/// Runs (or resumes) meta-training in `run_dir` with the learner on backend `B` (its
/// default device), computing meta-steps with `engine` (the host engine works on host
/// arrays, so a GPU backend needs [`Engine::Tensor`]); evaluation always runs on the CPU.
pub fn run_on<B: burn::tensor::backend::Backend>(
    config: &TrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
    engine: Engine,
) -> Result<RunOutcome> {
    let single = ScaleOut::default();
    run_core::<B>(config, run_dir, models_dir, resume, quiet, engine, &single)
}

/// A hash of what every node of a data-parallel run must share: the configuration (without
/// the data folder's path, which may differ between machines), the step and the parameters.
fn run_fingerprint<B: burn::tensor::backend::Backend>(
    config: &TrainConfig,
    learner: &macaw_core::MetaLearner<B>,
) -> Result<u64> {
    let shared = TrainConfig {
        data_dir: PathBuf::new(),
        ..config.clone()
    };
    let h = peers::Fingerprint::default()
        .bytes(&serde_json::to_vec(&shared)?)
        .bytes(&learner.optimizer.step.to_le_bytes());
    let h = learner.host_params().iter().fold(h, |h, t| h.floats(t));
    Ok(h.finish())
}

fn run_core<B: burn::tensor::backend::Backend>(
    config: &TrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
    engine: Engine,
    scale: &ScaleOut,
) -> Result<RunOutcome> {
    config.validate()?;
    let env = config.env_name()?;
    let leader = scale.is_leader();
    let quiet = quiet || !leader;
    let ckpt_path = run_dir.join("checkpoint.safetensors");
    // The other nodes of a data-parallel run read the folder (a checkpoint to resume from)
    // and write nothing.
    let _lock = if leader {
        Some(open_run_folder(run_dir, config, &ckpt_path, resume)?)
    } else {
        None
    };

    let (train, train_adapt) = load_split_buffers(config, &config.train_tasks)?;
    let (_, test_adapt) = load_split_buffers(config, &config.test_tasks)?;
    let resuming = resume && ckpt_path.exists();
    let mut learner: Learner<B> = if resuming {
        let bytes = std::fs::read(&ckpt_path)
            .with_context(|| format!("reading {}", ckpt_path.display()))?;
        let l = Learner::from_checkpoint(&bytes)
            .with_context(|| format!("reading {}", ckpt_path.display()))?;
        l.check_run(config)
            .with_context(|| format!("resuming from {}", ckpt_path.display()))?;
        l
    } else {
        let model = initial_model(config)?;
        Learner::new(model_file::from_bytes::<B>(
            &model_file::to_bytes(&model),
            &Default::default(),
        )?)?
    };
    learner.set_engine(engine);
    let start = learner.steps();
    let mut peers = if scale.is_single() {
        None
    } else {
        let meta = learner.meta_mut("data-parallel meta-training (--peers, --nodes)")?;
        let mut p = peers::Peers::<B>::start(scale, &meta.layout, &meta.config)?;
        p.agree(run_fingerprint(config, meta)?, start)?;
        Some(p)
    };
    let steps_csv = run_dir.join("steps.csv");
    let eval_csv = run_dir.join("eval.csv");
    let (mut step_rows, mut eval_rows) = if leader {
        kept_logs(
            run_dir,
            start,
            resume,
            config.log_cadence(),
            |r: &StepRow| r.step,
        )?
    } else {
        Default::default()
    };
    let seconds0 = step_rows.last().map_or(0.0, |r| r.seconds);
    let mut last_checkpoint = resuming.then_some(start);

    let bar = step_bar(quiet, config.steps, start)?;
    let t0 = Instant::now();
    let plain_log = !quiet && !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let (tasks, n_in, n_out) = (
        config.macaw.outer.tasks_per_step,
        config.macaw.inner.batch_size,
        config.macaw.outer.batch_size,
    );
    let evaluate = |learner: &Learner<B>| -> Result<EvalRow> {
        let policy = eval::adaptable(learner.cpu_model()?, &config.fine_tune);
        let r = eval::evaluate(
            env,
            models_dir,
            policy.as_ref(),
            &config.test_tasks,
            &test_adapt,
            n_in,
            config.seed ^ 0xe7a1,
        )?;
        Ok(EvalRow::new(learner.steps(), &r))
    };
    if leader && start == 0 && eval_rows.is_empty() {
        eval_rows.push(evaluate(&learner)?);
    }
    for step in start..config.steps {
        let mut rng = rand::rngs::StdRng::seed_from_u64(
            config.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step,
        );
        let batch = sample_meta_batch_split(&train_adapt, &train, tasks, n_in, n_out, &mut rng)?;
        let report = match peers.as_mut() {
            Some(p) => p.step(
                learner.meta_mut("data-parallel meta-training")?,
                &batch,
                step,
            ),
            None => learner.step(&batch),
        }
        .with_context(|| format!("meta-step {}", step + 1))?;
        let done = report.step;
        if done % config.log_every == 0 {
            step_rows.push(StepRow {
                step: done,
                value_inner: report.value_inner,
                policy_inner: report.policy_inner,
                value_outer: report.value_outer,
                policy_outer: report.policy_outer,
                seconds: seconds0 + t0.elapsed().as_secs_f64(),
            });
        }
        let eval_now = leader && (done % config.eval_every == 0 || done == config.steps);
        let checkpoint_now =
            leader && (done % config.checkpoint_every == 0 || done == config.steps);
        if eval_now || checkpoint_now {
            if test_step_var("MACAW_TEST_NAN_AFTER_STEP") == Some(done) {
                learner.poison_for_test()?;
            }
            if !learner.is_finite() {
                let kept = match last_checkpoint {
                    Some(s) => format!(
                        "the last good checkpoint {} (step {s}) is kept",
                        ckpt_path.display()
                    ),
                    None => "no checkpoint was written yet".to_string(),
                };
                bail!(
                    "meta-step {done}: the parameters or Adam's moments went non-finite (NaN or \
                     infinite) after the update; stopping without a checkpoint: {kept} (a lower \
                     learning rate may help)"
                );
            }
        }
        if eval_now {
            let row = evaluate(&learner)?;
            if plain_log {
                // Progress bars are hidden when stderr is not a terminal (nohup, CI): say
                // where the run is at every evaluation instead.
                eprintln!(
                    "step {done}/{}: test return adapted {:.1}, unadapted {:.1}{}; value loss {:.4}, policy loss {:.4}; {:.2} steps/s",
                    config.steps,
                    row.adapted,
                    row.unadapted,
                    row.success_note(),
                    report.value_outer,
                    report.policy_outer,
                    (done - start) as f64 / t0.elapsed().as_secs_f64()
                );
            }
            eval_rows.push(row);
        }
        if let Some(last) = eval_rows.last() {
            bar.set_message(format!(
                "value {:.3} policy {:.3} | return adapted {:.1} unadapted {:.1} (step {})",
                report.value_outer, report.policy_outer, last.adapted, last.unadapted, last.step
            ));
        }
        bar.inc(1);
        if checkpoint_now {
            // Logs first: a kill between them and the checkpoint leaves logs beyond the
            // checkpoint, which the resume drops; the other order would lose rows for good.
            write_rows(&steps_csv, &step_rows)?;
            write_rows(&eval_csv, &eval_rows)?;
            plots(run_dir, &step_rows, &eval_rows)?;
            durable::test_pause("MACAW_TEST_PAUSE_BEFORE_CHECKPOINT");
            write_atomic(&ckpt_path, &learner.checkpoint())?;
            last_checkpoint = Some(done);
            durable::test_pause("MACAW_TEST_PAUSE_AFTER_CHECKPOINT");
        }
    }
    bar.finish();
    Ok(RunOutcome {
        model: learner.cpu_model()?,
        evals: eval_rows,
    })
}

/// Tests only: the step number in the environment variable `var`, if any.
fn test_step_var(var: &str) -> Option<u64> {
    std::env::var(var).ok()?.parse().ok()
}

/// Prepares a run folder: takes its lock (`<run>/lock`; a second writer is refused with the
/// pid of the first), removes temporary files that killed writers left, then with `resume`
/// checks that its `config.json` holds `config`; without, refuses a folder that already
/// holds a `checkpoint`; then writes `config.json`. The folder is the caller's while the
/// returned lock lives.
#[must_use = "the run folder is locked only while the returned lock lives"]
pub fn open_run_folder<C: Serialize + for<'de> Deserialize<'de> + PartialEq>(
    run_dir: &Path,
    config: &C,
    checkpoint: &Path,
    resume: bool,
) -> Result<DirLock> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let lock = DirLock::acquire(
        &run_dir.join("lock"),
        &format!("run folder {}", run_dir.display()),
    )?;
    durable::clean_stale_tmp(run_dir);
    let config_path = run_dir.join("config.json");
    if resume {
        let saved: C = serde_json::from_slice(&std::fs::read(&config_path).with_context(|| {
            format!(
                "--resume needs {} from an earlier run",
                config_path.display()
            )
        })?)
        .with_context(|| format!("{} is not this kind of run's config", config_path.display()))?;
        if &saved != config {
            bail!(
                "the run folder {} holds a run with another configuration",
                run_dir.display()
            );
        }
    } else if checkpoint.exists() {
        bail!(
            "{} already holds a run: pass --resume to continue it or choose another --run",
            run_dir.display()
        );
    } else if let Ok(bytes) = std::fs::read(&config_path) {
        if serde_json::from_slice::<C>(&bytes).is_err() {
            bail!(
                "{} holds another kind of run (its config.json is not this command's): choose another --run",
                run_dir.display()
            );
        }
    }
    write_atomic(
        &config_path,
        serde_json::to_string_pretty(config)?.as_bytes(),
    )?;
    Ok(lock)
}

/// When a run writes log rows: `steps.csv` at every multiple of `log_every`, `eval.csv` at
/// step 0, every multiple of `eval_every` and the last step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogCadence {
    /// Meta-steps between rows of `steps.csv`.
    pub log_every: u64,
    /// Meta-steps between rows of `eval.csv`.
    pub eval_every: u64,
    /// The run's last step (always evaluated).
    pub steps: u64,
}

impl LogCadence {
    /// The steps of the `steps.csv` rows a run has written once it reached `start`.
    fn step_rows(self, start: u64) -> impl Iterator<Item = u64> {
        let every = self.log_every.max(1);
        (1..=start / every).map(move |k| k * every)
    }

    /// The steps of the `eval.csv` rows a run has written once it reached `start`.
    fn eval_rows(self, start: u64) -> impl Iterator<Item = u64> {
        let every = self.eval_every.max(1);
        let last = (self.steps <= start && !self.steps.is_multiple_of(every)).then_some(self.steps);
        std::iter::once(0)
            .chain((1..=start / every).map(move |k| k * every))
            .chain(last)
    }
}

/// The rows of `steps.csv` and `eval.csv` in `run_dir` a run starts from: none for a fresh
/// run; for a resumed one, those up to its checkpoint's step `start` (the later ones are
/// logged again, identically). The kept rows must be exactly the ones `cadence` wrote up to
/// `start`, so that the resumed logs equal an uninterrupted run's: a file with a missing,
/// repeated or foreign row is an error that names it. A file that is not there is accepted
/// with a warning (the resumed run then logs only the steps after `start`).
pub fn kept_logs<S: for<'de> Deserialize<'de>>(
    run_dir: &Path,
    start: u64,
    resume: bool,
    cadence: LogCadence,
    step: fn(&S) -> u64,
) -> Result<(Vec<S>, Vec<EvalRow>)> {
    if !resume {
        return Ok((Vec::new(), Vec::new()));
    }
    Ok((
        rows_until(
            &run_dir.join("steps.csv"),
            start,
            step,
            cadence.step_rows(start),
        )?,
        rows_until(
            &run_dir.join("eval.csv"),
            start,
            |r: &EvalRow| r.step,
            cadence.eval_rows(start),
        )?,
    ))
}

/// The rows of a run's CSV up to step `start` (what a resumed run keeps: the logs are written
/// before each checkpoint, so they may hold rows after it, which the resumed run writes
/// again), checked against the steps `expected` of the rows up to `start`.
fn rows_until<T: for<'de> Deserialize<'de>>(
    path: &Path,
    start: u64,
    step: fn(&T) -> u64,
    mut expected: impl Iterator<Item = u64>,
) -> Result<Vec<T>> {
    if !path.exists() {
        eprintln!(
            "warning: {} is missing: the resumed run logs only the steps after {start}",
            path.display()
        );
        return Ok(Vec::new());
    }
    let rows: Vec<T> = read_rows::<T>(path)?
        .into_iter()
        .filter(|r| step(r) <= start)
        .collect();
    let damaged = |what: String| {
        anyhow::anyhow!(
            "{} does not match the checkpoint at step {start}: {what} (the file was edited or \
             damaged); restore it, or remove it to resume without its rows up to step {start}",
            path.display()
        )
    };
    for r in &rows {
        match expected.next() {
            Some(want) if want == step(r) => {}
            Some(want) => {
                return Err(damaged(format!(
                    "a row for step {want} was expected, step {} found",
                    step(r)
                )))
            }
            None => {
                return Err(damaged(format!(
                    "the row for step {} is one too many",
                    step(r)
                )))
            }
        }
    }
    if let Some(want) = expected.next() {
        return Err(damaged(format!("the row for step {want} is missing")));
    }
    Ok(rows)
}

/// A progress bar over a run's `len` steps from `start` (hidden when `quiet`).
pub fn step_bar(quiet: bool, len: u64, start: u64) -> Result<ProgressBar> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len}  {per_sec}  eta {eta}  {msg}")
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    bar.set_position(start);
    Ok(bar)
}

/// One curve of rows: `(step, value)` per row.
pub fn series<T>(name: &str, rows: &[T], step: fn(&T) -> u64, value: fn(&T) -> f64) -> Series {
    Series {
        name: name.into(),
        points: rows.iter().map(|r| (step(r) as f64, value(r))).collect(),
    }
}

/// `returns.png`: the mean test return of each evaluation, `adapted` and `unadapted` named
/// as the learner calls them.
pub fn returns_chart(
    run_dir: &Path,
    evals: &[EvalRow],
    x_label: &str,
    adapted: &str,
    unadapted: &str,
) -> Result<()> {
    let step = |r: &EvalRow| r.step;
    line_chart(
        &run_dir.join("returns.png"),
        "mean return on the test tasks",
        x_label,
        "return",
        &[
            series(adapted, evals, step, |r| r.adapted),
            series(unadapted, evals, step, |r| r.unadapted),
        ],
    )
}

fn plots(run_dir: &Path, steps: &[StepRow], evals: &[EvalRow]) -> Result<()> {
    if !steps.is_empty() {
        let step = |r: &StepRow| r.step;
        line_chart(
            &run_dir.join("losses.png"),
            "outer losses",
            "meta-step",
            "loss",
            &[
                series("value (outer)", steps, step, |r| r.value_outer),
                series("policy AWR (outer)", steps, step, |r| r.policy_outer),
            ],
        )?;
    }
    returns_chart(run_dir, evals, "meta-step", "adapted", "unadapted")
}

/// Writes the model and one adaptation batch per test task (256 transitions drawn
/// uniformly, as the evaluation protocol does) to `dir`.
pub fn export(model: &MacawModel<Cpu>, config: &TrainConfig, dir: &Path, seed: u64) -> Result<()> {
    let env = config.env_name()?;
    std::fs::create_dir_all(dir.join("batches"))?;
    write_atomic(&dir.join("model.safetensors"), &model_file::to_bytes(model))?;
    let (_, buffers) = load_split_buffers(config, &config.test_tasks)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    for (&task, buf) in config.test_tasks.iter().zip(&buffers) {
        let b = buf.gather(&buf.uniform_indices(config.macaw.inner.batch_size, &mut rng));
        let mut f = b.to_tensor_file();
        f.metadata.insert("env".into(), env.as_str().into());
        f.metadata.insert("task".into(), task.to_string());
        write_atomic(
            &dir.join("batches").join(format!("task-{task}.safetensors")),
            &f.to_bytes(),
        )?;
    }
    Ok(())
}

/// Where a run exports without `--out`: `<run>/export/`, for every variant and split,
/// so that a run never replaces a tracked model such as `models/<env>/`.
pub fn default_export_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("export")
}

/// `native meta-train`.
pub fn command(models_dir: &Path, args: &MetaTrainArgs) -> Result<()> {
    macaw_core::tune_allocator();
    let config = cli_config::resolve(args)?;
    let scale = args.scale_out()?;
    scale.validate(config.macaw.outer.tasks_per_step)?;
    let missing = cli_config::missing_tasks(&config)?;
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
        cli_config::collect_missing(models_dir, &config, &missing, args.data_preset)?;
    }
    let run_dir = args
        .common
        .run
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(config.run_name()));
    // Only node 0 exports; its export folder is checked before the run.
    let export_dir = scale
        .is_leader()
        .then(|| cli_config::export_dir(args, &run_dir))
        .transpose()?;
    let outcome = run_scaled(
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
        peers::print_line(&format!(
            "node {} of {}: {} meta-steps done; node 0 wrote the run folder and the model",
            scale.node, scale.nodes, config.steps
        ));
        return Ok(());
    };
    export(&outcome.model, &config, &export_dir, config.seed)?;
    if let Some(last) = outcome.evals.last() {
        peers::print_line(&format!(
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder with `steps.csv` rows every 10 steps and `eval.csv` rows every 50 up to
    /// step `upto`.
    fn logged_run(name: &str, upto: u64) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("macaw-kept-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let steps: Vec<StepRow> = (1..=upto / 10)
            .map(|k| StepRow {
                step: 10 * k,
                value_inner: 1.0,
                policy_inner: 2.0,
                value_outer: 3.0,
                policy_outer: 4.0,
                seconds: k as f64,
            })
            .collect();
        let evals: Vec<EvalRow> = (0..=upto / 50)
            .map(|k| EvalRow {
                step: 50 * k,
                adapted: -1.0,
                unadapted: -2.0,
                adapted_success: None,
                unadapted_success: None,
            })
            .collect();
        write_rows(&dir.join("steps.csv"), &steps).unwrap();
        write_rows(&dir.join("eval.csv"), &evals).unwrap();
        dir
    }

    const CADENCE: LogCadence = LogCadence {
        log_every: 10,
        eval_every: 50,
        steps: 200,
    };

    fn kept(dir: &Path, start: u64) -> Result<(Vec<StepRow>, Vec<EvalRow>)> {
        kept_logs(dir, start, true, CADENCE, |r: &StepRow| r.step)
    }

    /// A resume keeps exactly the rows up to its checkpoint, also when the logs run past it.
    #[test]
    fn kept_logs_are_the_rows_up_to_the_checkpoint() {
        let dir = logged_run("ok", 150);
        let (s, e) = kept(&dir, 100).unwrap();
        assert_eq!(
            s.iter().map(|r| r.step).collect::<Vec<_>>(),
            (1..=10).map(|k| 10 * k).collect::<Vec<_>>()
        );
        assert_eq!(
            e.iter().map(|r| r.step).collect::<Vec<_>>(),
            vec![0, 50, 100]
        );
        // The last step is evaluated even off the cadence.
        let c = LogCadence {
            steps: 120,
            ..CADENCE
        };
        assert_eq!(c.eval_rows(120).collect::<Vec<_>>(), vec![0, 50, 100, 120]);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A log with a row missing, repeated or off the cadence is an error naming the file,
    /// not a resumed log with a hole.
    #[test]
    fn damaged_logs_are_refused_on_resume() {
        for (edit, needle) in [
            (
                "20,1.0,2.0,3.0,4.0,2.0\n",
                "a row for step 20 was expected, step 30 found",
            ),
            (
                "100,1.0,2.0,3.0,4.0,10.0\n",
                "the row for step 100 is missing",
            ),
        ] {
            let dir = logged_run("missing", 100);
            let p = dir.join("steps.csv");
            let text = std::fs::read_to_string(&p).unwrap();
            let cut = text.replacen(edit, "", 1);
            assert_ne!(cut, text, "{edit}");
            std::fs::write(&p, cut).unwrap();
            let err = format!("{:#}", kept(&dir, 100).unwrap_err());
            assert!(
                err.contains("steps.csv does not match the checkpoint at step 100")
                    && err.contains(needle),
                "{err}"
            );
            std::fs::remove_dir_all(&dir).ok();
        }
        let dir = logged_run("repeated", 100);
        let p = dir.join("eval.csv");
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("100,-1.0,-2.0,,\n");
        std::fs::write(&p, text).unwrap();
        let err = format!("{:#}", kept(&dir, 100).unwrap_err());
        assert!(
            err.contains("eval.csv") && err.contains("the row for step 100 is one too many"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A removed log resumes, without its earlier rows.
    #[test]
    fn a_removed_log_resumes_without_its_rows() {
        let dir = logged_run("removed", 100);
        std::fs::remove_file(dir.join("eval.csv")).unwrap();
        let (s, e) = kept(&dir, 100).unwrap();
        assert_eq!((s.len(), e.len()), (10, 0));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// An `eval.csv` written before the success columns existed still resumes.
    #[test]
    fn eval_rows_without_success_columns_read_back() {
        let dir = std::env::temp_dir().join(format!("macaw-evalrows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.join("old.csv");
        std::fs::write(&old, "step,adapted,unadapted\n0,-1.5,-2.5\n").unwrap();
        let rows: Vec<EvalRow> = read_rows(&old).unwrap();
        assert_eq!(rows[0].adapted_success, None);
        assert_eq!(rows[0].unadapted, -2.5);
        let new = dir.join("new.csv");
        let mut row = rows[0].clone();
        row.adapted_success = Some(0.4);
        write_rows(&new, &[rows[0].clone(), row.clone()]).unwrap();
        assert_eq!(
            read_rows::<EvalRow>(&new).unwrap(),
            vec![rows[0].clone(), row]
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
