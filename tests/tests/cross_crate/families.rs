//! The family numbers the web package hands the demo page (`taskFamilies()`, read by
//! web/www/cheetah.js and point_goal.js instead of copies) against native's environments:
//! the sizes of an observation and an action, the frame skip in the step's dt, the reward
//! of a step, the episode length, the goals and directions, the tasks and the test split (the
//! reset noise is not checked here);
//! and the point-goal family's against the core's. The page's tests take the test split
//! from the same export (web/e2e/core.mjs).

use macaw_core::synthetic::PointGoal;
use macaw_tests::tiny_export;
use native::envs::{self, EnvName, TaskParams};
use serde_json::Value;

fn families() -> Value {
    serde_json::from_str(&macaw_web::task_families()).unwrap()
}

fn usizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .unwrap_or_else(|| panic!("{v} is not an array"))
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{v} is not an array"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn the_page_gets_the_numbers_of_natives_cheetah_environments() {
    let f = families();
    let c = &f["cheetah"];
    let models = &tiny_export().models_dir;
    let ctrl_cost = c["ctrlCost"].as_f64().unwrap();
    for (name, family, task) in [
        (EnvName::CheetahVel, &f["cheetahVel"], 23),
        (EnvName::CheetahDir, &f["cheetahDir"], 1),
    ] {
        assert_eq!(family["numTasks"].as_u64(), Some(name.num_tasks() as u64));
        assert_eq!(usizes(&family["testTasks"]), name.split().test, "{name}");
        assert_eq!(c["obsDim"].as_u64(), Some(name.obs_dim() as u64));
        assert_eq!(c["actDim"].as_u64(), Some(name.act_dim() as u64));
        assert_eq!(
            c["frameSkip"].as_u64(),
            Some(name.mujoco().unwrap().frame_skip() as u64)
        );
        assert_eq!(c["episodeLen"].as_u64(), Some(name.episode_len() as u64));

        let mut env = envs::make(name.mujoco().unwrap(), models, task).unwrap();
        for k in 0..name.num_tasks() {
            let want = match env.task_params_of(k).unwrap() {
                TaskParams::Velocity { goal_velocity } => (goal_velocity, "goalVelocities"),
                TaskParams::Direction { direction } => (direction, "directions"),
                p => panic!("{name} task {k} has {p:?}"),
            };
            assert_eq!(floats(&family[want.1])[k], want.0, "{name} task {k}");
        }
        assert_eq!(env.dt(), env.timestep() * c["frameSkip"].as_f64().unwrap());

        // A step's reward, as the page computes it from v_x and |a|^2 with these numbers.
        let obs = env.reset(3).to_vec();
        assert_eq!(obs.len(), c["obsDim"].as_u64().unwrap() as usize);
        let mut a: Vec<f32> = (0..name.act_dim()).map(|i| 0.2 * i as f32 - 0.5).collect();
        for t in 0..name.episode_len() {
            a.rotate_left(1);
            let x0 = env.qpos()[0];
            let s = env.step(&a).unwrap();
            let (reward, truncated) = (s.reward, s.truncated);
            let vx = (env.qpos()[0] - x0) / env.dt();
            let sq: f64 = a.iter().map(|&v| f64::from(v) * f64::from(v)).sum();
            let page = match env.task_params() {
                TaskParams::Velocity { .. } => {
                    let goal = floats(&family["goalVelocities"])[task];
                    -(vx - goal).abs() - ctrl_cost * sq
                }
                _ => floats(&family["directions"])[task] * vx - ctrl_cost * sq,
            };
            assert!(
                (reward - page).abs() < 1e-9,
                "{name} step {t}: {reward} vs {page}"
            );
            assert_eq!(truncated, t + 1 == name.episode_len(), "{name} step {t}");
        }
    }
}

#[test]
fn the_page_gets_the_cores_point_goal_family() {
    let f = &families()["pointGoal"];
    let p = PointGoal::default();
    assert_eq!(f["tasks"].as_u64(), Some(p.tasks as u64));
    assert_eq!(f["radius"].as_f64(), Some(f64::from(p.radius)));
    assert_eq!(f["speed"].as_f64().map(|s| s as f32), Some(p.speed));
    assert_eq!(f["horizon"].as_u64(), Some(p.horizon as u64));
    assert_eq!(usizes(&f["testTasks"]), p.test_tasks());
}
