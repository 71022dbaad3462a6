//! Native reference actions of an exported Cheetah model (the page's Cheetah-Vel and
//! Cheetah-Dir models), for the page's wasm-vs-native check (`e2e/page.test.mjs`): loads the
//! model with `macaw_core::model_file`, adapts it with `macaw_core::Adapter` on one task's
//! exported batch, and writes `web/tests/fixtures/<folder name>.expected.json`
//! (`cheetah-vel.expected.json`, `cheetah-dir.expected.json`): 16 observations (every 16th of
//! the batch), the unadapted actions (`meta`) and the adapted ones (`adapted`), with the
//! model's size and training steps so that a stale file is recognised.
//!
//! Run from the repository root after every new export:
//! `cargo run --release -p macaw-web --example cheetah_reference [MODEL_DIR [TASK]]`
//! (default `models/cheetah-vel`, task 15; the page's Cheetah-Dir check uses
//! `models/cheetah-dir 1`). `native::cheetah_reference_is_current` fails when the stored
//! actions no longer match the models in `models/cheetah-vel/` and `models/cheetah-dir/`.

use std::path::PathBuf;

use macaw_core::batch::read_batch_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{model_file, Adapter, Cpu};
use serde_json::json;

const OBSERVATIONS: usize = 16;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "models/cheetah-vel".into()));
    let task: usize = args.next().map_or(Ok(15), |t| t.parse())?;
    let model_path = dir.join("model.safetensors");
    let batch_path = dir.join("batches").join(format!("task-{task}.safetensors"));
    let model_bytes =
        std::fs::read(&model_path).map_err(|e| format!("reading {}: {e}", model_path.display()))?;
    let batch_bytes =
        std::fs::read(&batch_path).map_err(|e| format!("reading {}: {e}", batch_path.display()))?;

    let device = Default::default();
    let model = model_file::from_bytes::<Cpu>(&model_bytes, &device)?;
    let (o, a) = (model.info.obs_dim, model.info.act_dim);
    let train_steps = model.info.train_steps;
    let batch = read_batch_file(&TensorFile::from_bytes(&batch_bytes)?, 0, o, a)?;
    let stride = (batch.len / OBSERVATIONS).max(1);
    let obs: Vec<Vec<f32>> = (0..OBSERVATIONS.min(batch.len))
        .map(|i| batch.obs[i * stride * o..(i * stride + 1) * o].to_vec())
        .collect();

    let adapter = Adapter::new(model);
    let mut meta_actor = adapter.meta_actor();
    let mut adapted_actor = adapter.adapt(&batch)?;
    let actions = |actor: &mut macaw_core::Actor| -> Result<Vec<Vec<f32>>, macaw_core::MacawError> {
        obs.iter().map(|x| actor.act(x)).collect()
    };
    let meta = actions(&mut meta_actor)?;
    let adapted = actions(&mut adapted_actor)?;
    let moved = meta
        .iter()
        .flatten()
        .zip(adapted.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);

    let out = json!({
        "about": "native actions of models/<env>/model.safetensors for fixed observations, \
                  unadapted and adapted on the batch (web/examples/cheetah_reference.rs)",
        "model": model_path.to_string_lossy().replace('\\', "/"),
        "batch": batch_path.to_string_lossy().replace('\\', "/"),
        "task": task,
        "modelBytes": model_bytes.len(),
        "trainSteps": train_steps,
        "obs": obs,
        "meta": meta,
        "adapted": adapted,
    });
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| format!("{} has no folder name", dir.display()))?;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("tests/fixtures/{name}.expected.json"));
    std::fs::write(&path, serde_json::to_string(&out)? + "\n")?;
    println!(
        "wrote {} ({} observations, task {task}; adaptation moves the actions by up to {moved:.3})",
        path.display(),
        obs.len()
    );
    Ok(())
}
