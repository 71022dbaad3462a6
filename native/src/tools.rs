//! What the commands around a trained model share (`eval`, `conformance`, `finetune`, in the
//! command layer [`crate::cli`]): reading a model and its family, the default model and
//! tasks, where rollouts are recorded, the check of a conformance batch and the row of the
//! fine-tuning CSV.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use macaw_core::batch::read_batch_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{model_file, Cpu, MacawModel};

use crate::envs::EnvName;

/// Reads a model file with a message that names it.
pub fn read_model(path: &Path) -> Result<MacawModel<Cpu>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading the model {}", path.display()))?;
    model_file::from_bytes::<Cpu>(&bytes, &Default::default())
        .with_context(|| format!("{} is not a usable model file", path.display()))
}

/// The family of a model (or the one asked for, which must have the same sizes).
pub fn model_env(model: &MacawModel<Cpu>, asked: Option<&str>) -> Result<EnvName> {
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
pub fn default_tasks(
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
pub fn chosen_model(asked: Option<&Path>, env: &str) -> PathBuf {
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
pub fn recording_path(dir: &Path, env: EnvName, task: usize, kind: &str) -> PathBuf {
    dir.join(format!("{env}-task{task}-{kind}.json"))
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
pub struct CurveRow {
    /// Task id.
    pub task: usize,
    /// Extra environment steps.
    pub extra_steps: u64,
    /// Mean deterministic return.
    pub ret: f64,
}
