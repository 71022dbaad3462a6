//! Cheetah-Dir and Cheetah-Vel on the gym HalfCheetah model (`half_cheetah.xml`, timestep
//! 0.01, frame skip 5, dt 0.05).
//!
//! - Observation (20): qpos[1..9] (8, all but the x position), qvel (9), and the torso's
//!   position as gym's `get_body_com("torso")` returns it (`data.xpos` of the torso body,
//!   i.e. the body frame origin, which gym calls the centre of mass) (3).
//! - v_x = (`qpos[0]` after - `qpos[0]` before) / dt.
//! - Cheetah-Dir: reward d * v_x - 0.05 |a|^2, d = +1 (task 0) or -1 (task 1); train = test.
//! - Cheetah-Vel: reward -|v_x - v_goal| - 0.05 |a|^2, 40 goals v_i = 0.075 (i + 1);
//!   test tasks {2, 7, 15, 23, 26}, train = the other 35.
//! - Cheetah-Vel-OOD (appendix C.2: train goals in [0, 2], test goals in [2, 3], 13 test
//!   tasks): the same 40 goals (so the Cheetah-Vel buffers serve both); train = tasks 0..=25
//!   (goals 0.075 ..= 1.95, all 26 goals below 2), test = tasks 27..=39 (goals 2.1 ..= 3.0,
//!   13 tasks). Task 26 (goal 2.025) is in neither split, which keeps a gap between the
//!   training range and the test goals.
//! - No termination; reset noise qpos + U(-0.1, 0.1), qvel + 0.1 N(0, 1).
//!
//! These numbers are defined once, in `macaw_core::families::cheetah` (re-exported here),
//! which the demo page reads through the web package.

use std::ops::RangeInclusive;

use mujoco_rs::prelude::MjModel;
use rand::Rng;
use rand_distr::StandardNormal;

use super::{
    check_action, check_state, rng, sum_sq, Env, EnvError, MujocoEnv, StepResult, TaskParams,
    EPISODE_LEN,
};
use crate::mujoco::Sim;

// The numbers that define the tasks, shared with the demo page through the core.
pub use macaw_core::families::cheetah::{
    direction, goal_velocity, ACT_DIM, CTRL_COST, FRAME_SKIP, NUM_DIR_TASKS, NUM_VEL_TASKS,
    OBS_DIM, RESET_QPOS_NOISE, RESET_QVEL_STD, VEL_TEST,
};

/// Cheetah-Vel-OOD train task ids (goals <= 2).
pub const OOD_TRAIN: RangeInclusive<usize> = 0..=25;
/// Cheetah-Vel-OOD test task ids (13 goals in [2, 3]).
pub const OOD_TEST: RangeInclusive<usize> = 27..=39;

/// Cheetah-Dir reward.
pub fn dir_reward(direction: f64, v_x: f64, action: &[f32]) -> f64 {
    direction * v_x - CTRL_COST * sum_sq(action)
}

/// Cheetah-Vel reward.
pub fn vel_reward(goal: f64, v_x: f64, action: &[f32]) -> f64 {
    -(v_x - goal).abs() - CTRL_COST * sum_sq(action)
}

/// Cheetah-Dir, Cheetah-Vel or Cheetah-Vel-OOD.
#[derive(Debug)]
pub struct Cheetah {
    name: MujocoEnv,
    sim: Sim,
    task: usize,
    torso: usize,
    obs: Vec<f32>,
    elapsed: usize,
    scratch_qpos: Vec<f64>,
    scratch_qvel: Vec<f64>,
}

impl Cheetah {
    /// Makes the environment on `model` (the loaded `half_cheetah.xml`) and `task`, reset
    /// with seed 0. Panics if `name` is not a Cheetah family.
    pub fn new(name: MujocoEnv, model: MjModel, task: usize) -> Result<Self, EnvError> {
        assert!(matches!(
            name,
            MujocoEnv::CheetahDir | MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod
        ));
        name.check_task(task)?;
        let sim = Sim::new(model, FRAME_SKIP, name.model_file())?;
        let torso = sim.body_id("torso")?;
        let (nq, nv) = (sim.nq(), sim.nv());
        let mut env = Self {
            name,
            sim,
            task,
            torso,
            obs: vec![0.0; name.obs_dim()],
            elapsed: 0,
            scratch_qpos: vec![0.0; nq],
            scratch_qvel: vec![0.0; nv],
        };
        env.reset(0);
        Ok(env)
    }

    fn write_obs(&mut self) {
        let qpos = self.sim.qpos();
        let qvel = self.sim.qvel();
        let com = self.sim.body_xpos(self.torso);
        let values = qpos[1..].iter().chain(qvel).chain(com.iter());
        for (o, &v) in self.obs.iter_mut().zip(values) {
            *o = v as f32;
        }
    }

    fn reward(&self, v_x: f64, action: &[f32]) -> f64 {
        match self.name {
            MujocoEnv::CheetahDir => dir_reward(direction(self.task), v_x, action),
            _ => vel_reward(goal_velocity(self.task), v_x, action),
        }
    }
}

impl Env for Cheetah {
    fn name(&self) -> MujocoEnv {
        self.name
    }
    fn dt(&self) -> f64 {
        self.sim.dt()
    }
    fn timestep(&self) -> f64 {
        self.sim.timestep()
    }
    fn model(&self) -> &MjModel {
        self.sim.model()
    }
    fn nq(&self) -> usize {
        self.sim.nq()
    }
    fn nv(&self) -> usize {
        self.sim.nv()
    }
    fn task(&self) -> usize {
        self.task
    }
    fn set_task(&mut self, task: usize) -> Result<(), EnvError> {
        self.name.check_task(task)?;
        self.task = task;
        Ok(())
    }
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError> {
        self.name.check_task(task)?;
        Ok(match self.name {
            MujocoEnv::CheetahDir => TaskParams::Direction {
                direction: direction(task),
            },
            _ => TaskParams::Velocity {
                goal_velocity: goal_velocity(task),
            },
        })
    }
    fn reset(&mut self, seed: u64) -> &[f32] {
        let mut rng = rng(seed);
        for (q, &q0) in self.scratch_qpos.iter_mut().zip(self.sim.qpos0()) {
            *q = q0 + rng.random_range(-RESET_QPOS_NOISE..RESET_QPOS_NOISE);
        }
        for v in self.scratch_qvel.iter_mut() {
            let z: f64 = rng.sample(StandardNormal);
            *v = RESET_QVEL_STD * z;
        }
        self.sim.set_state(&self.scratch_qpos, &self.scratch_qvel);
        self.elapsed = 0;
        self.write_obs();
        &self.obs
    }
    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<&[f32], EnvError> {
        check_state(self.name, qpos, qvel, self.sim.nq(), self.sim.nv())?;
        self.sim.set_state(qpos, qvel);
        self.elapsed = 0;
        self.write_obs();
        Ok(&self.obs)
    }
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError> {
        check_action(self.name, action)?;
        let x_before = self.sim.qpos()[0];
        self.sim.step(action);
        let v_x = (self.sim.qpos()[0] - x_before) / self.sim.dt();
        let reward = self.reward(v_x, action);
        self.elapsed += 1;
        self.write_obs();
        Ok(StepResult {
            obs: &self.obs,
            reward,
            terminated: false,
            truncated: self.elapsed >= EPISODE_LEN,
        })
    }
    fn observation(&self) -> &[f32] {
        &self.obs
    }
    fn qpos(&self) -> &[f64] {
        self.sim.qpos()
    }
    fn qvel(&self) -> &[f64] {
        self.sim.qvel()
    }
    fn elapsed_steps(&self) -> usize {
        self.elapsed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goals_follow_the_formula() {
        assert!((goal_velocity(0) - 0.075).abs() < 1e-12);
        assert!((goal_velocity(39) - 3.0).abs() < 1e-12);
        assert!((goal_velocity(2) - 0.225).abs() < 1e-12);
    }

    #[test]
    fn dir_reward_terms() {
        let a = [1.0f32, 0.0, 0.0, 0.0, 0.0, -2.0];
        // |a|^2 = 5 -> control cost 0.25.
        assert!((dir_reward(1.0, 2.0, &a) - (2.0 - 0.25)).abs() < 1e-12);
        assert!((dir_reward(-1.0, 2.0, &a) - (-2.0 - 0.25)).abs() < 1e-12);
        assert_eq!(dir_reward(1.0, 0.0, &[0.0; 6]), 0.0);
    }

    #[test]
    fn vel_reward_terms() {
        let a = [0.5f32; 6]; // |a|^2 = 1.5 -> cost 0.075
        assert!((vel_reward(1.0, 1.0, &a) + 0.075).abs() < 1e-12);
        assert!((vel_reward(1.0, 0.25, &[0.0; 6]) + 0.75).abs() < 1e-12);
        assert!((vel_reward(1.0, 1.75, &[0.0; 6]) + 0.75).abs() < 1e-12);
    }

    #[test]
    fn splits() {
        let s = MujocoEnv::CheetahVel.split();
        assert_eq!(s.test, vec![2, 7, 15, 23, 26]);
        assert_eq!(s.train.len(), 35);
        assert!(s.train.iter().all(|t| !s.test.contains(t)));
        let d = MujocoEnv::CheetahDir.split();
        assert_eq!(d.train, vec![0, 1]);
        assert_eq!(d.test, vec![0, 1]);
        assert_eq!(direction(0), 1.0);
        assert_eq!(direction(1), -1.0);
    }

    #[test]
    fn ood_split_is_out_of_distribution() {
        let s = MujocoEnv::CheetahVelOod.split();
        assert_eq!(s.test.len(), 13);
        assert_eq!(s.train.len(), 26);
        for &t in &s.train {
            let g = goal_velocity(t);
            assert!((0.0..=2.0).contains(&g), "train goal {g}");
        }
        for &t in &s.test {
            let g = goal_velocity(t);
            assert!(g > 2.0 && g <= 3.0 + 1e-12, "test goal {g}");
        }
        assert!(s.train.iter().all(|t| !s.test.contains(t)));
    }
}
