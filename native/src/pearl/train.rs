//! `native pearl-train`: Offline PEARL on a task family's offline buffers, in a run folder
//! like meta-training's: `config.json`, `steps.csv` (losses), `eval.csv` (returns at each
//! evaluation), `checkpoint.bin` (every network, V's target and the Adam states, written
//! atomically), `losses.png`, `returns.png`, and at the end `final.json` (the evaluation with
//! several rollouts per task). Every step draws its tasks, contexts, batches and noise from
//! a generator seeded by (seed, step), so `--resume` repeats exactly what the uninterrupted
//! run does. No environment interaction during training.
//!
//! As in `meta-train`: the logs are written before each checkpoint (a resume drops rows after
//! the checkpoint and logs them again, so they equal an uninterrupted run's but for the
//! wall-clock `seconds`), the checkpoint carries a SHA-256 of its contents
//! ([`crate::data::durable::seal_bytes`]) and must match `config.json` and the run's steps on
//! resume, and the run folder is locked (`<run>/lock`) while the run writes it.
//!
//! Evaluation follows MACAW's protocol with the same 256 test transitions: infer z (the
//! posterior mean) from them, roll out the mean action for one episode; "unadapted" is the
//! policy at the prior's mean, z = 0.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use burn::backend::Autodiff;
use macaw_core::batch::TaskBuffer;
use macaw_core::Cpu;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::agent::context_rows;
use super::encoder::ContextSpec;
use super::engine::{Learner, PearlEngine};
use super::learner::{PearlBatch, PearlConfig, PearlStats};
use crate::data::durable::{self, open_sealed, seal_bytes};
use crate::data::format::{select_buffer, write_atomic};
use crate::envs::{EnvName, Family};
use crate::plot::line_chart;
use crate::train::eval::{self, EvalOptions, EvalResult};
use crate::train::{
    kept_logs, load_buffers, open_run_folder, returns_chart, series, step_bar, write_rows, EvalRow,
    LogCadence, Preset,
};

/// The tensor engine's backend: burn's autodiff over the CPU backend.
pub type PearlBackend = Autodiff<Cpu>;

/// Everything a run needs; written to the run folder as `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PearlTrainConfig {
    /// Task family.
    pub env: String,
    /// PEARL's hyperparameters.
    pub pearl: PearlConfig,
    /// Gradient steps.
    pub steps: u64,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Log losses every this many steps.
    pub log_every: u64,
    /// Folder with the offline data (`<data>/<env>/task-<k>.safetensors`).
    pub data_dir: PathBuf,
    /// Training tasks.
    pub train_tasks: Vec<usize>,
    /// Test tasks.
    pub test_tasks: Vec<usize>,
    /// Transitions z is inferred from at evaluation (256 in MACAW's protocol).
    pub eval_batch: usize,
    /// Deterministic rollouts per test task in the final evaluation.
    pub final_rollouts: usize,
    /// Seed of initialisation, sampling and evaluation.
    pub seed: u64,
    /// The learner's implementation (`host` for new runs; runs configured before the choice
    /// existed are `tensor`). The engines differ in f32 rounding only.
    #[serde(default = "PearlEngine::before_the_choice")]
    pub engine: PearlEngine,
}

impl PearlTrainConfig {
    /// The configuration of a preset (the scale of MACAW's presets: 10,000 steps by
    /// default, 1,000,000 for the paper's, 4 for a smoke test).
    pub fn new(env: EnvName, preset: Preset, data_dir: PathBuf, seed: u64) -> Self {
        let (steps, eval_every, checkpoint_every, log_every) = match preset {
            Preset::Default => (10_000, 1_000, 1_000, 50),
            Preset::Paper => (1_000_000, 10_000, 10_000, 100),
            Preset::Smoke => (4, 2, 2, 1),
        };
        let split = env.split();
        let mut pearl = PearlConfig::default();
        if env.family() == Family::MetaWorld {
            // Table 3's Meta-World column.
            pearl.tasks_per_step = 16;
            pearl.context_size = 750;
            pearl.hidden = vec![512; 3];
            pearl.z_dim = 8;
        }
        pearl.tasks_per_step = pearl.tasks_per_step.min(split.train.len());
        Self {
            env: env.as_str().into(),
            pearl,
            steps,
            eval_every,
            checkpoint_every,
            log_every,
            data_dir,
            train_tasks: split.train,
            test_tasks: split.test,
            eval_batch: 256,
            final_rollouts: 10,
            seed,
            engine: PearlEngine::Host,
        }
    }

    /// The family.
    pub fn env_name(&self) -> Result<EnvName> {
        self.env
            .parse::<EnvName>()
            .map_err(|e| anyhow::anyhow!("{e}"))
    }

    /// The run folder's name under `runs/`: `<env>-pearl[-tasks<n>]-seed<s>`.
    pub fn run_name(&self) -> String {
        let mut name = format!("{}-pearl", self.env);
        if self
            .env_name()
            .is_ok_and(|e| e.split().train != self.train_tasks)
        {
            name += &format!("-tasks{}", self.train_tasks.len());
        }
        name + &format!("-seed{}", self.seed)
    }

    /// Checks what would otherwise fail later.
    pub fn validate(&self) -> Result<()> {
        self.pearl.validate()?;
        let env = self.env_name()?;
        crate::limits::count("steps", self.steps, crate::limits::MAX_TRAIN_STEPS)?;
        crate::limits::count_usize("eval_batch", self.eval_batch, crate::limits::MAX_BATCH)?;
        crate::limits::count_usize(
            "final_rollouts",
            self.final_rollouts,
            crate::limits::MAX_ROLLOUTS,
        )?;
        if self.eval_every == 0 || self.checkpoint_every == 0 || self.log_every == 0 {
            bail!("eval_every, checkpoint_every and log_every must be positive");
        }
        if self.train_tasks.is_empty() || self.test_tasks.is_empty() {
            bail!("a run needs at least one training task and one test task");
        }
        for &t in self.train_tasks.iter().chain(&self.test_tasks) {
            env.check_task(t)?;
        }
        if self.train_tasks.len() < self.pearl.tasks_per_step {
            bail!(
                "{} training tasks but {} tasks per step",
                self.train_tasks.len(),
                self.pearl.tasks_per_step
            );
        }
        if self.eval_batch == 0 || self.final_rollouts == 0 {
            bail!("the evaluation needs a positive batch and at least one rollout");
        }
        Ok(())
    }

    /// The context of the family's transitions.
    pub fn spec(&self) -> Result<ContextSpec> {
        let env = self.env_name()?;
        Ok(ContextSpec {
            obs_dim: env.obs_dim(),
            act_dim: env.act_dim(),
            next_obs: self.pearl.next_obs_in_context,
        })
    }
}

/// The data of one step: `config.tasks_per_step` distinct tasks of `buffers`, from each
/// `context_size` context transitions and `batch_size` RL transitions, drawn uniformly and
/// independently. With `blind`, every context row is zero, so z carries no information about
/// the task (the z-free baseline of the tests).
pub fn sample_batch(
    config: &PearlConfig,
    spec: &ContextSpec,
    buffers: &[TaskBuffer],
    blind: bool,
    rng: &mut ChaCha8Rng,
) -> Result<PearlBatch> {
    let t = config.tasks_per_step;
    anyhow::ensure!(
        buffers.len() >= t,
        "{} task buffers for {t} tasks per step",
        buffers.len()
    );
    let mut b = PearlBatch {
        tasks: t,
        context_len: config.context_size,
        batch_len: config.batch_size,
        ..PearlBatch::default()
    };
    let (o, a) = (spec.obs_dim, spec.act_dim);
    for task in sample(rng, buffers.len(), t) {
        let buf = &buffers[task];
        anyhow::ensure!(!buf.is_empty(), "an empty task buffer");
        anyhow::ensure!(
            buf.obs_dim == o && buf.act_dim == a,
            "a buffer of observations {} and actions {}, expected {o} and {a}",
            buf.obs_dim,
            buf.act_dim
        );
        let ctx = buf.uniform_indices(config.context_size, rng);
        if blind {
            b.context
                .extend(std::iter::repeat_n(0.0, ctx.len() * spec.width()));
        } else {
            b.context.extend(context_rows(spec, buf, &ctx));
        }
        let rl = select_buffer(buf, &buf.uniform_indices(config.batch_size, rng));
        b.obs.extend(rl.obs);
        b.actions.extend(rl.actions);
        b.rewards.extend(rl.rewards);
        b.next_obs.extend(rl.next_obs);
        b.terminals.extend(rl.terminals);
    }
    Ok(b)
}

/// The generator of step `step` of a run with `seed`.
pub fn step_rng(seed: u64, step: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ step ^ 0x9ea71)
}

/// One logged step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PearlStepRow {
    /// Gradient step.
    pub step: u64,
    /// Sum of the twin Q losses.
    pub q_loss: f64,
    /// V's loss.
    pub v_loss: f64,
    /// Policy loss.
    pub policy_loss: f64,
    /// KL of the posterior to the prior, mean over the step's tasks.
    pub kl: f64,
    /// Mean min(Q1, Q2) at the data's actions ([`PearlStats::q_data`]); absent (0) in logs
    /// written before this column existed.
    #[serde(default)]
    pub q_data: f64,
    /// Mean min(Q1, Q2) at the policy's actions ([`PearlStats::q_policy`]).
    #[serde(default)]
    pub q_policy: f64,
    /// Mean log-density of the policy's actions.
    #[serde(default)]
    pub log_pi: f64,
    /// The policy's distance from the data's actions ([`PearlStats::action_gap`]).
    #[serde(default)]
    pub action_gap: f64,
    /// Wall-clock seconds of training since the run started, summed over its processes.
    pub seconds: f64,
}

/// A finished run.
pub struct PearlOutcome {
    /// The trained learner.
    pub learner: Learner,
    /// Every periodic evaluation.
    pub evals: Vec<EvalRow>,
    /// The final evaluation with `final_rollouts` rollouts per task.
    pub last: EvalResult,
}

/// The file a run's learner is checkpointed to.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoint.bin")
}

/// Runs (or resumes) Offline PEARL in `run_dir`.
pub fn run(
    config: &PearlTrainConfig,
    run_dir: &Path,
    models_dir: &Path,
    resume: bool,
    quiet: bool,
) -> Result<PearlOutcome> {
    config.validate()?;
    let env = config.env_name()?;
    let spec = config.spec()?;
    let ckpt_path = checkpoint_path(run_dir);
    let _lock = open_run_folder(run_dir, config, &ckpt_path, resume)?;

    let train = load_buffers(&config.data_dir, env, &config.train_tasks)?;
    let test = load_buffers(&config.data_dir, env, &config.test_tasks)?;
    let mut learner = if resume && ckpt_path.exists() {
        let bytes = std::fs::read(&ckpt_path)
            .with_context(|| format!("reading {}", ckpt_path.display()))?;
        let payload = open_sealed(&ckpt_path, &bytes, "PEARL checkpoint")?;
        let l =
            Learner::load(payload).with_context(|| format!("reading {}", ckpt_path.display()))?;
        if l.engine() != config.engine {
            bail!(
                "{} was written by the {} engine, the run's configuration says {}",
                ckpt_path.display(),
                l.engine().as_str(),
                config.engine.as_str()
            );
        }
        if l.config() != &config.pearl || l.spec() != spec {
            bail!(
                "{} holds another configuration's learner",
                ckpt_path.display()
            );
        }
        if l.steps() > config.steps {
            bail!(
                "{} is at step {}, beyond the run's {} steps",
                ckpt_path.display(),
                l.steps(),
                config.steps
            );
        }
        l
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        Learner::new(config.engine, config.pearl.clone(), spec, &mut rng)?
    };
    let start = learner.steps();
    let steps_csv = run_dir.join("steps.csv");
    let eval_csv = run_dir.join("eval.csv");
    let (mut step_rows, mut eval_rows) = kept_logs(
        run_dir,
        start,
        resume,
        LogCadence {
            log_every: config.log_every,
            eval_every: config.eval_every,
            steps: config.steps,
        },
        |r: &PearlStepRow| r.step,
    )?;
    let seconds0 = step_rows.last().map_or(0.0, |r| r.seconds);
    let evaluate = |learner: &Learner, rollouts: usize| -> Result<EvalResult> {
        let agent = learner.agent()?;
        let opts = EvalOptions {
            batch_size: config.eval_batch,
            rollouts,
            seed: config.seed ^ 0xe7a1,
            record: false,
        };
        Ok(eval::evaluate_with(env, models_dir, &agent, &config.test_tasks, &test, opts)?.0)
    };
    let row = |learner: &Learner, r: &EvalResult| EvalRow::new(learner.steps(), r);
    if start == 0 && eval_rows.is_empty() {
        eval_rows.push(row(&learner, &evaluate(&learner, 1)?));
    }

    let bar = step_bar(quiet, config.steps, start)?;
    let plain_log = !quiet && !std::io::IsTerminal::is_terminal(&std::io::stderr());
    let t0 = Instant::now();
    for step in start..config.steps {
        let mut rng = step_rng(config.seed, step);
        let batch = sample_batch(&config.pearl, &spec, &train, false, &mut rng)?;
        let stats: PearlStats = learner
            .step(&batch, &mut rng)
            .with_context(|| format!("PEARL step {}", step + 1))?;
        if !stats.is_finite() {
            bail!(
                "PEARL's losses went non-finite at step {} ({stats:?}); the last checkpoint is in {}",
                step + 1,
                run_dir.display()
            );
        }
        let done = learner.steps();
        if done % config.log_every == 0 {
            step_rows.push(PearlStepRow {
                step: done,
                q_loss: stats.q_loss,
                v_loss: stats.v_loss,
                policy_loss: stats.policy_loss,
                kl: stats.kl,
                q_data: stats.q_data,
                q_policy: stats.q_policy,
                log_pi: stats.log_pi,
                action_gap: stats.action_gap,
                seconds: seconds0 + t0.elapsed().as_secs_f64(),
            });
        }
        if done % config.eval_every == 0 || done == config.steps {
            let r = row(&learner, &evaluate(&learner, 1)?);
            if plain_log {
                eprintln!(
                    "step {done}/{}: test return after inference {:.1}, prior z {:.1}{}; Q loss {:.3}, KL {:.3}, Q at the data's actions {:.1}, at the policy's {:.1}; {:.2} steps/s",
                    config.steps,
                    r.adapted,
                    r.unadapted,
                    r.success_note(),
                    stats.q_loss,
                    stats.kl,
                    stats.q_data,
                    stats.q_policy,
                    (done - start) as f64 / t0.elapsed().as_secs_f64()
                );
            }
            eval_rows.push(r);
        }
        let last = eval_rows.last().expect("evaluated at start");
        bar.set_message(format!(
            "Q {:.3} KL {:.3} | return inferred {:.1} prior {:.1} (step {})",
            stats.q_loss, stats.kl, last.adapted, last.unadapted, last.step
        ));
        bar.inc(1);
        if done % config.checkpoint_every == 0 || done == config.steps {
            // Logs first (see the module's documentation).
            write_rows(&steps_csv, &step_rows)?;
            write_rows(&eval_csv, &eval_rows)?;
            plots(run_dir, &step_rows, &eval_rows, config.eval_batch)?;
            durable::test_pause("MACAW_TEST_PAUSE_BEFORE_CHECKPOINT");
            write_atomic(&ckpt_path, &seal_bytes(&learner.save()?))?;
            durable::test_pause("MACAW_TEST_PAUSE_AFTER_CHECKPOINT");
        }
    }
    bar.finish_and_clear();
    let last = evaluate(&learner, config.final_rollouts)?;
    write_atomic(
        &run_dir.join("final.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "step": learner.steps(),
            "rollouts_per_task": config.final_rollouts,
            "test_tasks": config.test_tasks,
            "result": last,
        }))?
        .as_bytes(),
    )?;
    Ok(PearlOutcome {
        learner,
        evals: eval_rows,
        last,
    })
}

fn plots(
    run_dir: &Path,
    steps: &[PearlStepRow],
    evals: &[EvalRow],
    eval_batch: usize,
) -> Result<()> {
    if !steps.is_empty() {
        let step = |r: &PearlStepRow| r.step;
        line_chart(
            &run_dir.join("losses.png"),
            "PEARL losses",
            "step",
            "loss",
            &[
                series("Q (sum of both)", steps, step, |r| r.q_loss),
                series("V", steps, step, |r| r.v_loss),
                series("KL", steps, step, |r| r.kl),
            ],
        )?;
        line_chart(
            &run_dir.join("q-values.png"),
            "PEARL critics: min(Q1, Q2)",
            "step",
            "Q",
            &[
                series("at the data's actions", steps, step, |r| r.q_data),
                series("at the policy's actions", steps, step, |r| r.q_policy),
            ],
        )?;
    }
    returns_chart(
        run_dir,
        evals,
        "step",
        &format!("z inferred from {eval_batch} transitions"),
        "z = 0 (prior mean)",
    )
}
