//! The conformance files across the crates: a conformance batch the core writes from the
//! batches `native` exported passes native's check and reads back, task by task, in the web
//! package; `native conformance` on it, with either engine, writes an output whose adapted
//! parameters, loaded as a model in the web package, act as the web package's own adaptation
//! on that task does.

use macaw_core::batch::read_batch_file;
use macaw_core::conformance;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{model_file, Cpu, TaskBatch};
use macaw_tests::{tiny_export, tiny_run};
use macaw_web::{batch_file, MacawPolicy};
use native::cli::conformance::{ConformanceArgs, ConformanceEngine};
use native::envs::EnvName;
use native::tools;

/// How closely the conformance output's adapted policy must act like the web package's
/// adaptation: the web package adapts with the host engine; the tensor engine's output sums
/// in other orders (f32 rounding, about 1e-6 on these actions), and the host engine's adapts
/// all tasks at once.
const ENGINES_TOL: f32 = 1e-4;

#[test]
fn conformance_files_round_trip_through_native_and_the_web_package() {
    let export = tiny_export();
    let env = EnvName::CheetahVel;
    let (obs_dim, act_dim) = (env.obs_dim(), env.act_dim());
    let tasks = &export.config.test_tasks;
    let batches: Vec<_> = tasks
        .iter()
        .map(|&t| {
            let file = TensorFile::from_bytes(&export.batch_bytes(t)).unwrap();
            read_batch_file(&file, 0, obs_dim, act_dim).unwrap()
        })
        .collect();

    // The core writes the conformance batch: the exported batches as inner and outer data.
    let device = Default::default();
    let inner = TaskBatch::<Cpu>::from_host(&batches, &device).unwrap();
    let batch_bytes = conformance::batch_file(&inner, &inner).to_bytes();
    tools::check_conformance_batch(&batch_bytes, obs_dim, act_dim).unwrap();
    for (t, b) in batches.iter().enumerate() {
        assert_eq!(
            &batch_file::read(&batch_bytes, t, obs_dim, act_dim).unwrap(),
            b
        );
    }
    assert!(batch_file::read(&batch_bytes, batches.len(), obs_dim, act_dim).is_err());

    // `native conformance` on the exported model and that batch, with each engine.
    let dir = tiny_run::tmp("cross-conformance");
    std::fs::write(dir.join("batch.safetensors"), &batch_bytes).unwrap();
    for engine in [ConformanceEngine::Host, ConformanceEngine::Tensor] {
        let args = ConformanceArgs {
            model: export.dir.join("model.safetensors"),
            batch: dir.join("batch.safetensors"),
            out: dir.join(format!("out-{engine:?}.safetensors")),
            force: false,
            engine,
        };
        native::cli::conformance::run(&args).unwrap();
        let out = TensorFile::from_bytes(&std::fs::read(&args.out).unwrap()).unwrap();

        let model = model_file::to_tensor_file(&tools::read_model(&args.model).unwrap());
        let n_tasks = tasks.len();
        for (name, t) in &model.tensors {
            let grad = &out.tensors[&format!("grad.{name}")];
            assert_eq!(grad.shape, t.shape, "{engine:?}: grad.{name}");
            assert!(
                grad.data.iter().all(|v| v.is_finite()),
                "{engine:?}: grad.{name}"
            );
        }
        for loss in ["value_inner", "policy_inner", "value_outer", "policy_outer"] {
            assert_eq!(out.tensors[&format!("loss.{loss}")].shape, vec![n_tasks]);
        }
        assert!(out.tensors["objective"].data[0].is_finite());

        // Task by task: the model with the output's adapted tensors, as the web package loads
        // it, acts as the web package's adaptation on the conformance batch of that task.
        let obs = &batches[0].obs[..8 * obs_dim];
        for t in 0..n_tasks {
            let mut adapted_model = model.clone();
            let mut replaced = 0;
            for (name, tensor) in adapted_model.tensors.iter_mut() {
                if let Some(a) = out.tensors.get(&format!("adapted.{name}")) {
                    assert_eq!(a.shape[0], n_tasks, "adapted.{name}");
                    assert_eq!(a.shape[1..], tensor.shape[..], "adapted.{name}");
                    let n = tensor.data.len();
                    tensor.data = a.data[t * n..(t + 1) * n].to_vec();
                    replaced += 1;
                }
            }
            assert!(replaced > 0, "the output holds adapted tensors");
            let mut from_output = MacawPolicy::new(&adapted_model.to_bytes()).unwrap();
            let mut web = MacawPolicy::new(&model.to_bytes()).unwrap();
            web.adapt_batch_file(&batch_bytes, t).unwrap();
            for o in obs.chunks(obs_dim) {
                let (a, b) = (from_output.act(o).unwrap(), web.act(o).unwrap());
                for (x, y) in a.iter().zip(&b) {
                    assert!(
                        (x - y).abs() <= ENGINES_TOL,
                        "{engine:?}, task {t}: {a:?} vs {b:?}"
                    );
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
