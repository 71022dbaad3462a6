//! `meta-train` end to end on a tiny data set made here from random behaviour: the run
//! folder's files, and a killed-and-resumed run equal to an uninterrupted one.

use std::path::{Path, PathBuf};

use macaw_core::batch::Trajectory;
use native::data::format::{task_path, write_task_data};
use native::data::{DataMeta, TaskData};
use native::envs::{self, EnvName};
use native::mujoco::default_models_dir;
use native::train::{self, Preset, TrainConfig, Variant};
use rand::{Rng, SeedableRng};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macaw-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Two short random-action trajectories per task.
fn make_data(dir: &Path, env: EnvName, tasks: &[usize]) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for &task in tasks {
        let mut e = envs::make(env, &default_models_dir(), task).unwrap();
        let mut data = TaskData::new(DataMeta::new(env, task, 0.99, "random", "test", 0));
        for ep in 0..2u64 {
            let mut traj = Trajectory {
                obs: vec![e.reset(ep).to_vec()],
                ..Default::default()
            };
            for t in 0..30 {
                let a: Vec<f32> = (0..env.act_dim())
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let s = e.step(&a).unwrap();
                traj.actions.push(a);
                traj.rewards.push(s.reward as f32);
                let obs = s.obs.to_vec();
                if t + 1 < 30 {
                    traj.obs.push(obs);
                } else {
                    traj.last_obs = obs;
                }
            }
            data.push(&traj, &vec![0; 30]).unwrap();
        }
        write_task_data(&task_path(dir, env, task), &data).unwrap();
    }
}

fn tiny_config(data: PathBuf, steps: u64) -> TrainConfig {
    let env = EnvName::CheetahVel;
    let mut c = TrainConfig::new(env, Preset::Smoke, Variant::Macaw, data, 3);
    c.macaw.net.hidden = vec![16];
    c.macaw.net.head_hidden = vec![8];
    c.macaw.net.latent_dim = 4;
    c.macaw.inner.batch_size = 16;
    c.macaw.outer.batch_size = 16;
    c.macaw.outer.tasks_per_step = 2;
    c.train_tasks = vec![0, 1, 3];
    c.test_tasks = vec![2];
    c.steps = steps;
    c.eval_every = 2;
    c.checkpoint_every = 2;
    c.log_every = 1;
    c
}

#[test]
fn run_folder_and_resume() {
    let data = tmp("data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();

    let full_dir = tmp("full");
    let full = train::run(
        &tiny_config(data.clone(), 4),
        &full_dir,
        &models,
        false,
        true,
    )
    .unwrap();
    for f in [
        "config.json",
        "steps.csv",
        "eval.csv",
        "checkpoint.safetensors",
        "losses.png",
        "returns.png",
    ] {
        assert!(full_dir.join(f).is_file(), "run folder has {f}");
    }
    assert_eq!(
        full.evals.iter().map(|e| e.step).collect::<Vec<_>>(),
        vec![0, 2, 4]
    );
    assert!(full
        .evals
        .iter()
        .all(|e| e.adapted.is_finite() && e.unadapted.is_finite()));

    // "Killed" after its checkpoint at step 2, then resumed to step 4.
    let part_dir = tmp("part");
    let mut cfg = tiny_config(data.clone(), 4);
    cfg.steps = 2;
    train::run(&cfg, &part_dir, &models, false, true).unwrap();
    let err = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        false,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    // The interrupted run was configured for 2 steps; resuming it with 4 is another run.
    let err = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        true,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("another configuration"), "{err}");
    std::fs::write(
        part_dir.join("config.json"),
        serde_json::to_string(&tiny_config(data.clone(), 4)).unwrap(),
    )
    .unwrap();
    let resumed = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        true,
        true,
    )
    .unwrap();
    assert_eq!(
        resumed.model.params.to_host(),
        full.model.params.to_host(),
        "resumed == uninterrupted"
    );
    assert_eq!(resumed.evals, full.evals);
    assert!(!std::fs::read(part_dir.join("steps.csv"))
        .unwrap()
        .is_empty());

    // Export: the model file loads, one batch per test task.
    let export_dir = tmp("export");
    train::export(&full.model, &tiny_config(data.clone(), 4), &export_dir, 0).unwrap();
    let bytes = std::fs::read(export_dir.join("model.safetensors")).unwrap();
    macaw_core::model_file::from_bytes::<macaw_core::Cpu>(&bytes, &Default::default()).unwrap();
    assert!(export_dir.join("batches/task-2.safetensors").is_file());
}

#[test]
fn missing_data_says_how_to_collect() {
    let data = tmp("empty");
    let err = train::run(
        &tiny_config(data, 2),
        &tmp("nodata"),
        &default_models_dir(),
        false,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("collect"), "{err}");
}
