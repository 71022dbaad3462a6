//! A model `native` exports loads in the web package and acts there as native's evaluation
//! policy (`native::train::eval`) does on the same file, before and after adaptation on an
//! exported batch, along a MuJoCo rollout of native's environment.

use macaw_core::baseline::FineTuneConfig;
use macaw_core::batch::read_batch_file;
use macaw_core::tensor_file::TensorFile;
use macaw_core::Actor;
use macaw_core::TaskBuffer;
use macaw_tests::tiny_export;
use macaw_web::MacawPolicy;
use native::envs::{self, EnvName};
use native::tools;
use native::train::eval;

/// Rolls one episode of `task` out with native's actor and asks both policies for an action
/// at every observation: they must give the same numbers, since both run the core's actor on
/// the same parameters.
fn same_actions_along_a_rollout(web: &mut MacawPolicy, native: &mut Actor, task: usize) {
    let env_name = EnvName::CheetahVel;
    let mut env = envs::make(env_name.mujoco().unwrap(), &tiny_export().models_dir, task).unwrap();
    let mut obs = env.reset(7).to_vec();
    for t in 0..env_name.episode_len() {
        let a = native.act(&obs).unwrap();
        assert_eq!(web.act(&obs).unwrap(), a, "task {task}, step {t}");
        obs = env.step(&a).unwrap().obs.to_vec();
    }
}

#[test]
fn an_exported_model_acts_in_the_web_package_as_natively() {
    let export = tiny_export();
    let env = EnvName::CheetahVel;
    let mut web = MacawPolicy::new(&export.model_bytes()).unwrap();
    assert_eq!(web.env_id(), env.as_str());
    assert_eq!(
        (web.obs_dim(), web.act_dim()),
        (env.obs_dim(), env.act_dim())
    );
    assert_eq!(web.train_steps(), export.config.steps as f64);

    // Native's evaluation policy of the same file (`native eval --model`).
    let model = tools::read_model(&export.dir.join("model.safetensors")).unwrap();
    let policy = eval::adaptable(model, &FineTuneConfig::default());
    same_actions_along_a_rollout(&mut web, &mut policy.unadapted().unwrap(), 2);

    for &task in &export.config.test_tasks {
        // What `native eval --batches` reads, adapted on each transition once, in order
        // (the page's adaptation on the batch file).
        let bytes = export.batch_bytes(task);
        let file = TensorFile::from_bytes(&bytes).unwrap();
        let batch = read_batch_file(&file, 0, env.obs_dim(), env.act_dim()).unwrap();
        assert_eq!(batch.len, export.config.macaw.inner.batch_size);
        let all: Vec<usize> = (0..batch.len).collect();
        let mut adapted = policy
            .adapted(&TaskBuffer::from_batch(&batch), &all)
            .unwrap();
        web.adapt_batch_file(&bytes, 0).unwrap();
        assert!(web.adapted());
        same_actions_along_a_rollout(&mut web, &mut adapted, task);
        web.reset();
    }
}
