//! The commands around a trained model: `eval` (the protocol on any task set, with rollouts
//! recorded for the demos), `conformance` (the core's cross-check entry point on files) and
//! `finetune` (online fine-tuning after offline adaptation, appendix D.4, of a MACAW model
//! ([`crate::train::finetune`]) or a PEARL checkpoint ([`crate::pearl::finetune`])). They sit
//! above both [`crate::train`] and [`crate::pearl`], so neither imports the other's commands.
//! `export` is [`crate::train::export_run`].

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use macaw_core::baseline::FineTuneConfig;
use macaw_core::batch::read_batch_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{model_file, Cpu, MacawModel};

use crate::cli::conformance::ConformanceArgs;
use crate::cli::eval::EvalArgs;
use crate::cli::finetune::{FinetuneAlgo, FinetuneArgs};
use crate::data::format::write_atomic;
use crate::envs::EnvName;
use crate::train::eval::{self, EvalOptions};
use crate::train::finetune::{self as macaw_finetune, fine_tune_tasks, FineTuneOnline};
use crate::train::load_buffers;

/// Reads a model file with a message that names it.
pub fn read_model(path: &Path) -> Result<MacawModel<Cpu>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading the model {}", path.display()))?;
    model_file::from_bytes::<Cpu>(&bytes, &Default::default())
        .with_context(|| format!("{} is not a usable model file", path.display()))
}

/// The family of a model (or the one asked for, which must have the same sizes).
fn model_env(model: &MacawModel<Cpu>, asked: Option<&str>) -> Result<EnvName> {
    let name = asked.unwrap_or(&model.info.env_id);
    let env: EnvName = name.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    let obs = model.info.obs_dim - model.info.task_one_hot;
    if (obs, model.info.act_dim) != (env.obs_dim(), env.act_dim()) {
        bail!(
            "the model takes observations of size {obs} and gives actions of size {}, {env} has {} and {}",
            model.info.act_dim,
            env.obs_dim(),
            env.act_dim()
        );
    }
    Ok(env)
}

/// The model `eval` and `finetune` use without `--model` for family `env`: the standard
/// run's export `runs/<env>-macaw-seed0/export/model.safetensors` when it exists, else the
/// committed `models/<env>/model.safetensors` when that exists, else the standard run's
/// export (whose absence the error then names).
pub fn default_model(env: &str) -> PathBuf {
    let run = Path::new("runs")
        .join(format!("{env}-macaw-seed0"))
        .join("export")
        .join("model.safetensors");
    let committed = Path::new("models").join(env).join("model.safetensors");
    if !run.exists() && committed.exists() {
        committed
    } else {
        run
    }
}

/// `--tasks`, else the test tasks of the run that trained the model, else the family's test
/// split; which one is said on stderr when not given.
fn default_tasks(
    asked: Option<&[usize]>,
    info: &macaw_core::model::ModelInfo,
    env: EnvName,
) -> Vec<usize> {
    if let Some(t) = asked {
        return t.to_vec();
    }
    let (tasks, whose) = match &info.test_tasks {
        Some(t) => (t.clone(), "the model's test tasks"),
        None => (env.split().test.clone(), "the family's test split"),
    };
    let list: Vec<String> = tasks.iter().map(|t| t.to_string()).collect();
    eprintln!(
        "tasks: {} ({whose}; --tasks chooses others)",
        list.join(",")
    );
    tasks
}

/// `--model` or the default; which one is said on stderr.
fn chosen_model(asked: Option<&Path>, env: &str) -> PathBuf {
    match asked {
        Some(p) => {
            eprintln!("model: {}", p.display());
            p.to_path_buf()
        }
        None => {
            let p = default_model(env);
            eprintln!(
                "model: {} (the default; --model chooses another)",
                p.display()
            );
            p
        }
    }
}

/// Where `eval --out DIR` writes the first `kind` (`adapted` or `unadapted`) rollout of
/// `task`: `DIR/<env>-task<k>-<kind>.json`, the names the demos pair.
fn recording_path(dir: &Path, env: EnvName, task: usize, kind: &str) -> PathBuf {
    dir.join(format!("{env}-task{task}-{kind}.json"))
}

/// `native eval`.
pub fn eval_command(models_dir: &Path, a: &EvalArgs) -> Result<()> {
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

/// `native conformance`.
pub fn conformance_command(a: &ConformanceArgs) -> Result<()> {
    crate::output::check_fresh([&a.out], a.force)?;
    let model =
        std::fs::read(&a.model).with_context(|| format!("reading {}", a.model.display()))?;
    let batch =
        std::fs::read(&a.batch).with_context(|| format!("reading {}", a.batch.display()))?;
    let sizes = read_model(&a.model)?.info;
    check_conformance_batch(&batch, sizes.obs_dim, sizes.act_dim)
        .with_context(|| format!("{} is not a usable batch file", a.batch.display()))?;
    let out = macaw_core::conformance::run::<Cpu>(&model, &batch, &Default::default())
        .with_context(|| {
            format!(
                "conformance of {} on {}",
                a.model.display(),
                a.batch.display()
            )
        })?;
    write_atomic(&a.out, &out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Checks a conformance batch file with the validated batch reader before the core's
/// computation sees it: every task of `inner.*` and of `outer.*` must be a non-empty batch of
/// finite values with the model's sizes, and there must be at least one task (an empty file
/// would otherwise reach the matrix products).
pub fn check_conformance_batch(bytes: &[u8], obs_dim: usize, act_dim: usize) -> Result<()> {
    let file = TensorFile::from_bytes(bytes)?;
    let tasks = match file.tensors.get("inner.obs").map(|t| t.shape.as_slice()) {
        Some([t, _, _]) => *t,
        Some(s) => bail!("inner.obs has shape {s:?}, expected [T, N, {obs_dim}]"),
        None => bail!("it has no tensor inner.obs"),
    };
    if tasks == 0 {
        bail!("it holds 0 tasks (inner.obs has shape [0, ...])");
    }
    // The outer batches under the inner names, for the same reader.
    let mut outer = TensorFile::default();
    for (name, t) in &file.tensors {
        if let Some(field) = name.strip_prefix("outer.") {
            outer.insert(format!("inner.{field}"), t.shape.clone(), t.data.clone());
        }
    }
    for (part, f) in [("inner", &file), ("outer", &outer)] {
        for task in 0..tasks {
            read_batch_file(f, task, obs_dim, act_dim)
                .with_context(|| format!("{part} batch of task {task}"))?;
        }
    }
    let outer_tasks = outer.tensors.get("inner.obs").and_then(|t| t.shape.first());
    if outer_tasks != Some(&tasks) {
        bail!("inner and outer batches have different task counts");
    }
    Ok(())
}

/// One row of the fine-tuning CSV that `finetune --out` writes (and `native report` reads).
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct CurveRow {
    /// Task id.
    pub(crate) task: usize,
    /// Extra environment steps.
    pub(crate) extra_steps: u64,
    /// Mean deterministic return.
    pub(crate) ret: f64,
}

/// What `finetune` continues: a MACAW model, or a PEARL checkpoint's bytes.
enum Tuned {
    Macaw(Box<MacawModel<Cpu>>),
    Pearl(Vec<u8>),
}

/// The family of a PEARL checkpoint: the one asked for, or that of the run's config.json.
fn pearl_env(checkpoint: &Path, asked: Option<&str>) -> Result<EnvName> {
    let parse = |n: &str| n.parse::<EnvName>().map_err(|e| anyhow::anyhow!("{e}"));
    let path = checkpoint.with_file_name("config.json");
    let trained = match std::fs::read(&path) {
        Ok(bytes) => Some(parse(
            &serde_json::from_slice::<crate::pearl::train::PearlTrainConfig>(&bytes)
                .with_context(|| format!("{} is not a PEARL run's config", path.display()))?
                .env,
        )?),
        Err(_) => None,
    };
    match (asked.map(parse).transpose()?, trained) {
        (Some(a), Some(t)) if a.data_env() != t.data_env() => bail!(
            "the PEARL run in {} was trained on {t}, not {a}",
            path.display()
        ),
        (Some(a), _) => Ok(a),
        (None, Some(t)) => Ok(t),
        (None, None) => bail!(
            "no {} beside the checkpoint to say its family: pass --env",
            path.display()
        ),
    }
}

/// `native finetune`.
pub fn finetune_command(models_dir: &Path, a: &FinetuneArgs) -> Result<()> {
    if a.procedure != macaw_finetune::Procedure::Appendix && a.algo == FinetuneAlgo::Pearl {
        bail!("--procedure chooses MACAW's fine-tuning; PEARL+FT has one procedure (leave it out)");
    }
    let ab = &a.ablation;
    let ablated = ab.value_lr.is_some()
        || ab.policy_lr.is_some()
        || ab.grad_steps.is_some()
        || ab.policy_steps.is_some()
        || ab.warmup_trajectories.is_some()
        || ab.offline_in_pool.is_some();
    if ablated && a.algo == FinetuneAlgo::Pearl {
        bail!(
            "--value-lr, --policy-lr, --grad-steps, --policy-steps, --warmup-trajectories and \
             --offline-in-pool ablate MACAW's fine-tuning; PEARL+FT takes none of them"
        );
    }
    if ab.policy_steps.is_some() && a.procedure != macaw_finetune::Procedure::Authors {
        bail!(
            "--policy-steps counts the authors' separate policy steps; the appendix's procedure \
             steps both networks together (--grad-steps)"
        );
    }
    for (flag, lr) in [("--value-lr", ab.value_lr), ("--policy-lr", ab.policy_lr)] {
        if let Some(lr) = lr {
            if !(lr.is_finite() && (0.0..=1.0).contains(&lr)) {
                bail!("{flag} must be a learning rate in [0, 1], got {lr}");
            }
        }
    }
    for (flag, n) in [
        ("--grad-steps", ab.grad_steps),
        ("--policy-steps", ab.policy_steps),
        ("--warmup-trajectories", ab.warmup_trajectories),
    ] {
        if let Some(n) = n {
            crate::limits::count_usize(flag, n, 100_000)?;
        }
    }
    crate::limits::count_usize(
        "--eval-rollouts",
        a.eval_rollouts,
        crate::limits::MAX_ROLLOUTS,
    )?;
    if a.report_at.is_empty() {
        bail!("--report-at names no step count");
    }
    crate::output::check_fresh(a.out.iter(), a.force)?;
    let model_path = match (a.algo, &a.model) {
        (FinetuneAlgo::Macaw, asked) => chosen_model(
            asked.as_deref(),
            a.env.as_deref().unwrap_or("cheetah-vel-ood"),
        ),
        (FinetuneAlgo::Pearl, Some(p)) => {
            eprintln!("model: {}", p.display());
            p.clone()
        }
        (FinetuneAlgo::Pearl, None) => {
            let p = PathBuf::from("runs/cheetah-vel-ood-pearl-seed0/checkpoint.bin");
            eprintln!(
                "model: {} (the default; --model chooses another)",
                p.display()
            );
            p
        }
    };
    let (env, learner) = match a.algo {
        FinetuneAlgo::Macaw => {
            let model = read_model(&model_path)?;
            if model.info.task_one_hot > 0 {
                bail!(
                    "{} is a multi-task model; finetune takes a MACAW model",
                    model_path.display()
                );
            }
            (
                model_env(&model, a.env.as_deref())?,
                Tuned::Macaw(Box::new(model)),
            )
        }
        FinetuneAlgo::Pearl => {
            let bytes = std::fs::read(&model_path).with_context(|| {
                format!(
                    "reading the PEARL checkpoint {} (made by `pearl-train`)",
                    model_path.display()
                )
            })?;
            (
                pearl_env(&model_path, a.env.as_deref())?,
                Tuned::Pearl(bytes),
            )
        }
    };
    let tasks = match &learner {
        Tuned::Macaw(model) => default_tasks(a.tasks.as_deref(), &model.info, env),
        Tuned::Pearl(_) => a.tasks.clone().unwrap_or_else(|| env.split().test.clone()),
    };
    for &t in &tasks {
        env.check_task(t)?;
    }
    let mut report_at = a.report_at.clone();
    report_at.sort_unstable();
    report_at.dedup();
    let buffers = load_buffers(&a.data, env, &tasks)?;
    let mut settings = a.procedure.settings(FineTuneOnline {
        report_at: report_at.clone(),
        eval_rollouts: a.eval_rollouts,
        seed: a.seed,
        ablation: macaw_finetune::Ablation {
            value_lr: ab.value_lr,
            policy_lr: ab.policy_lr,
            policy_steps: ab.policy_steps,
            offline_in_pool: ab.offline_in_pool,
        },
        ..FineTuneOnline::default()
    });
    settings.grad_steps = ab.grad_steps.unwrap_or(settings.grad_steps);
    settings.warmup_trajectories = ab
        .warmup_trajectories
        .unwrap_or(settings.warmup_trajectories);
    if ablated {
        eprintln!(
            "ablation: {:?}; {} gradient steps per trajectory (the authors': value steps) after {} trajectories",
            settings.ablation, settings.grad_steps, settings.warmup_trajectories
        );
    }
    eprintln!(
        "fine-tuning procedure: {}",
        match settings.procedure {
            macaw_finetune::Procedure::Appendix => "appendix (the paper's D.4)",
            macaw_finetune::Procedure::Authors => "authors (the authors' code)",
        }
    );
    let curves = match &learner {
        Tuned::Macaw(model) => {
            fine_tune_tasks(env, models_dir, model, &tasks, &buffers, &settings)?
        }
        Tuned::Pearl(checkpoint) => crate::pearl::finetune::fine_tune_tasks(
            env, models_dir, checkpoint, &tasks, &buffers, &settings,
        )
        .with_context(|| format!("fine-tuning PEARL from {}", model_path.display()))?,
    };
    let mut rows = Vec::new();
    print!("task");
    for s in &report_at {
        print!("  {:>9}", format!("+{s}"));
    }
    println!();
    for c in &curves {
        print!("{:>4}", c.task);
        for &(s, r) in &c.returns {
            print!("  {r:>9.1}");
            rows.push(CurveRow {
                task: c.task,
                extra_steps: s,
                ret: r,
            });
        }
        println!();
    }
    print!("mean");
    for (i, _) in report_at.iter().enumerate() {
        let m = curves.iter().map(|c| c.returns[i].1).sum::<f64>() / curves.len().max(1) as f64;
        print!("  {m:>9.1}");
    }
    println!();
    if let Some(out) = &a.out {
        crate::train::write_rows(out, &rows)?;
    }
    Ok(())
}
