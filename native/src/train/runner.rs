//! The meta-training loop: a run started or resumed in its run folder, on the CPU or a GPU,
//! in one process or spread over data-parallel peers, with its evaluations, logs and
//! checkpoints (the order of their writing is what makes a kill at any instant safe; see
//! [`super`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use macaw_core::batch::sample_meta_batch_split;
use macaw_core::meta::Engine;
use macaw_core::{model_file, Cpu, MacawModel};
use rand::SeedableRng;

use super::learner::Learner;
use super::plots::plots;
use super::{
    eval, kept_logs, load_split_buffers, open_run_folder, peers, step_bar, write_rows, EvalRow,
    ScaleOut, StepRow, TrainBackend, TrainConfig, Variant,
};
use crate::data::durable;
use crate::data::format::write_atomic;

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
