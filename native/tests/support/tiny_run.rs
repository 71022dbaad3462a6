//! A tiny meta-training run for tests: random-action data and a small configuration.

use std::path::{Path, PathBuf};

use macaw_core::batch::Trajectory;
use native::data::format::{task_path, write_task_data};
use native::data::{DataMeta, TaskData};
use native::envs::{self, EnvName};
use native::mujoco::default_models_dir;
use native::train::{Preset, TrainConfig, Variant};
use rand::{Rng, SeedableRng};

/// A fresh temporary folder for this test process.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macaw-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Two short random-action trajectories per task.
pub fn make_data(dir: &Path, env: EnvName, tasks: &[usize]) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for &task in tasks {
        let mut e = envs::make(env.mujoco().unwrap(), &default_models_dir(), task).unwrap();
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

/// A MACAW run small enough for a test: tiny networks, 3 training tasks, 1 test task.
pub fn tiny_config(data: PathBuf, steps: u64) -> TrainConfig {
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
