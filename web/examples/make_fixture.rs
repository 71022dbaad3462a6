//! Writes the test fixture of the wasm-vs-native check into `web/tests/fixtures/`:
//!
//! - `quick.model.safetensors`: a model of the quick start's size (point robot, obs 2, act 2,
//!   the network of `macaw_core::synthetic::QuickStart`), meta-trained for a few steps;
//! - `quick.batch.safetensors`: one held-out goal's adaptation batch (single-task layout of
//!   `macaw_web::batch_file`);
//! - `quick.expected.safetensors`: observations `obs` `[M, 2]` and the native actions for
//!   them: `meta_actions` (unadapted), `adapted_actions` (adapted with the configured
//!   `inner.steps`), `adapted_actions_k2` (adapted with 2 steps).
//!
//! Run: `cargo run -p macaw-web --example make_fixture`. The test `native::fixture_is_current`
//! fails when the core's adaptation no longer reproduces the stored actions.

use macaw_core::batch::{sample_meta_batch, TaskBatch};
use macaw_core::synthetic::{QuickStart, ACT_DIM, OBS_DIM};
use macaw_core::tensor_file::TensorFile;
use macaw_core::{model_file, Cpu, MacawModel, MetaLearner, TaskBuffer};
use macaw_web::{batch_file, MacawPolicy};
use rand::{Rng, SeedableRng};

const META_STEPS: usize = 40;
const SEED: u64 = 3;
const TEST_TASK: usize = 2;
const OBSERVATIONS: usize = 16;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let qs = QuickStart::default();
    let config = qs.config.clone();
    let device = Default::default();
    let gamma = config.loss.gamma;
    let family = &qs.family;
    let train: Vec<TaskBuffer> = family
        .train_tasks()
        .iter()
        .map(|&t| family.behaviour_buffer(t, 10, gamma, SEED))
        .collect();
    let mut model = MacawModel::<Cpu>::init(
        "point-goal",
        OBS_DIM,
        ACT_DIM,
        config.clone(),
        SEED,
        &device,
    )?;
    let mut learner = MetaLearner::new(model.layout.clone(), config.clone(), model.params.clone())?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(SEED);
    for _ in 0..META_STEPS {
        let mb = sample_meta_batch(
            &train,
            config.outer.tasks_per_step,
            config.inner.batch_size,
            config.outer.batch_size,
            &mut rng,
        )?;
        learner.step(
            &TaskBatch::<Cpu>::from_host(&mb.inner, &device)?,
            &TaskBatch::<Cpu>::from_host(&mb.outer, &device)?,
        )?;
    }
    model.params = learner.params();
    model.info.train_steps = META_STEPS as u64;
    let model_bytes = model_file::to_bytes(&model);

    let test = family.behaviour_buffer(TEST_TASK, 10, gamma, SEED);
    let batch = test.gather(&test.uniform_indices(config.inner.batch_size, &mut rng));
    let batch_bytes = batch_file::write(&batch);

    let obs: Vec<f32> = (0..OBSERVATIONS * OBS_DIM)
        .map(|_| rng.random_range(-1.2f32..1.2))
        .collect();
    let mut policy = MacawPolicy::new(&model_bytes)?;
    let act_all = |p: &mut MacawPolicy| -> Result<Vec<f32>, macaw_web::WebError> {
        let mut out = Vec::new();
        for o in obs.chunks(OBS_DIM) {
            out.extend(p.act(o)?);
        }
        Ok(out)
    };
    let meta = act_all(&mut policy)?;
    policy.adapt_batch_file(&batch_bytes, 0)?;
    let adapted = act_all(&mut policy)?;
    policy.set_inner_steps(2)?;
    policy.adapt_batch_file(&batch_bytes, 0)?;
    let adapted_k2 = act_all(&mut policy)?;
    let change = meta
        .iter()
        .zip(&adapted)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    println!("largest action change by adaptation: {change:.4}");

    let mut expected = TensorFile::default();
    let shape = |w| vec![OBSERVATIONS, w];
    expected.insert("obs", shape(OBS_DIM), obs.clone());
    expected.insert("meta_actions", shape(ACT_DIM), meta);
    expected.insert("adapted_actions", shape(ACT_DIM), adapted);
    expected.insert("adapted_actions_k2", shape(ACT_DIM), adapted_k2);

    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    std::fs::create_dir_all(&dir)?;
    for (name, bytes) in [
        ("quick.model.safetensors", model_bytes),
        ("quick.batch.safetensors", batch_bytes),
        ("quick.expected.safetensors", expected.to_bytes()),
    ] {
        std::fs::write(dir.join(name), &bytes)?;
        println!("wrote {name} ({} bytes)", bytes.len());
    }
    Ok(())
}
