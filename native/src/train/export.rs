//! The export of a trained model: the model file and one adaptation batch per test task, in
//! the run's `export/` folder or another that holds no model yet, from a finished run or from
//! a run folder's last checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use macaw_core::{model_file, Cpu, MacawModel};
use rand::SeedableRng;

use super::learner::Learner;
use super::{load_split_buffers, TrainConfig};
use crate::data::format::write_atomic;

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

/// Where a run exports: [`default_export_dir`] without `out` (never a tracked folder such as
/// `models/<env>/`), or `out`, which must not hold a model already unless it is that default
/// folder (which a resumed run writes again). Checked before the run, so that a refused folder
/// costs no training.
pub fn export_dir(out: Option<&Path>, run_dir: &Path) -> Result<PathBuf> {
    match out {
        None => Ok(default_export_dir(run_dir)),
        Some(dir) => {
            let model = dir.join("model.safetensors");
            if model.exists() && dir != default_export_dir(run_dir) {
                bail!(
                    "{} already exists: choose another --out (or replace it on purpose with \
                     `native export --run {} --out {} --force`)",
                    model.display(),
                    run_dir.display(),
                    dir.display()
                );
            }
            Ok(dir.to_path_buf())
        }
    }
}

/// What [`export_run`] exported.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExportedRun {
    /// The meta-step of the checkpoint the model comes from.
    pub step: u64,
    /// The folder the model and its batches went to.
    pub dir: PathBuf,
}

/// Exports the model of the last checkpoint in `run_dir` (its `config.json` and
/// `checkpoint.safetensors`) with one adaptation batch per test task to `out` (default:
/// [`default_export_dir`]). A model already in that folder is an error unless `force`.
pub fn export_run(run_dir: &Path, out: Option<&Path>, force: bool) -> Result<ExportedRun> {
    let config_path = run_dir.join("config.json");
    let config: TrainConfig = serde_json::from_slice(
        &std::fs::read(&config_path)
            .with_context(|| format!("reading {}", config_path.display()))?,
    )
    .with_context(|| format!("{} is not a run configuration", config_path.display()))?;
    let ckpt = run_dir.join("checkpoint.safetensors");
    let learner = Learner::<Cpu>::from_checkpoint(
        &std::fs::read(&ckpt).with_context(|| format!("reading {}", ckpt.display()))?,
    )
    .with_context(|| format!("reading {}", ckpt.display()))?;
    let dir = out.map_or_else(|| default_export_dir(run_dir), Path::to_path_buf);
    crate::output::check_fresh([dir.join("model.safetensors")], force)?;
    export(&learner.model(), &config, &dir, config.seed)?;
    Ok(ExportedRun {
        step: learner.steps(),
        dir,
    })
}
