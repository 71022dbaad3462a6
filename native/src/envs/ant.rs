//! Ant-Dir on the gym Ant model (`ant.xml`: gear 150, RK4, timestep 0.01; frame skip 5,
//! dt 0.05).
//!
//! - Observation (27): qpos[2..15] (13: torso height, orientation quaternion, 8 joint
//!   angles) and qvel (14).
//! - Reward: v_xy . (cos t, sin t) - 0.5 |a|^2 - 0.0005 sum clip(cfrc_ext, -1, 1)^2 + 1,
//!   with v_xy the displacement of the torso (gym's `get_body_com("torso")`, the body
//!   frame, which for the Ant's torso sphere is also its centre of mass) over the step / dt.
//!   `cfrc_ext` (all bodies, 6 each) is filled by `mj_rnePostConstraint` after every step;
//!   without that call MuJoCo 2+ leaves it at zero.
//! - Terminates when the state is not finite or the torso z (`qpos[2]`) leaves [0.2, 1.0].
//! - Reset noise (gym's Ant): qpos + U(-0.1, 0.1) (all 15 entries, as gym does, quaternion
//!   included), qvel + 0.1 N(0, 1).
//! - 50 tasks: directions t_i ~ U(0, 2 pi) drawn in order from a ChaCha8 generator seeded
//!   with [`TASK_SEED`] (the reference's numpy draws cannot be reproduced, so this fixed
//!   seed defines this project's task set); test tasks {6, 17, 23, 30, 41}.

use std::f64::consts::PI;

use mujoco_rs::prelude::MjModel;
use rand::Rng;
use rand_distr::StandardNormal;

use super::{
    check_action, check_state, rng, sum_sq, Env, EnvError, MujocoEnv, StepResult, TaskParams,
    EPISODE_LEN,
};
use crate::mujoco::Sim;

/// Number of Ant-Dir tasks (directions).
pub const NUM_TASKS: usize = 50;
/// Held-out task ids; the other 45 are the train tasks.
pub const TEST_TASKS: [usize; 5] = [6, 17, 23, 30, 41];
/// Seed of the generator that draws the 50 directions.
pub const TASK_SEED: u64 = 0x00a1_7d1e;
/// Weight of the control cost, per unit of |a|^2.
pub const CTRL_COST: f64 = 0.5;
/// Weight of the contact cost, per unit of the sum of clipped `cfrc_ext` entries squared.
pub const CONTACT_COST: f64 = 0.5 * 1e-3;
/// Reward added every step (gym's healthy reward).
pub const SURVIVE_REWARD: f64 = 1.0;
/// Torso heights (`qpos[2]`) in which the episode goes on, bounds included.
pub const HEALTHY_Z: (f64, f64) = (0.2, 1.0);
/// Half-width of the uniform noise added to every `qpos` entry at reset.
pub const RESET_QPOS_NOISE: f64 = 0.1;
/// Standard deviation of the normal noise that makes up `qvel` at reset.
pub const RESET_QVEL_STD: f64 = 0.1;
/// Physics steps per environment step.
pub const FRAME_SKIP: usize = 5;

/// The 50 task directions (radians), always the same.
pub fn task_angles() -> [f64; NUM_TASKS] {
    let mut rng = rng(TASK_SEED);
    std::array::from_fn(|_| rng.random_range(0.0..2.0 * PI))
}

/// 0.0005 * sum of clip(f, -1, 1)^2 over all external-force entries.
pub fn contact_cost(cfrc_ext: &[[f64; 6]]) -> f64 {
    CONTACT_COST
        * cfrc_ext
            .iter()
            .flatten()
            .map(|&f| {
                let c = f.clamp(-1.0, 1.0);
                c * c
            })
            .sum::<f64>()
}

/// The Ant-Dir reward from the torso's planar velocity, the action and the contact forces.
pub fn reward(angle: f64, v_xy: [f64; 2], action: &[f32], cfrc_ext: &[[f64; 6]]) -> f64 {
    let forward = v_xy[0] * angle.cos() + v_xy[1] * angle.sin();
    forward - CTRL_COST * sum_sq(action) - contact_cost(cfrc_ext) + SURVIVE_REWARD
}

/// Whether the episode ends in this state.
pub fn terminated(qpos: &[f64], qvel: &[f64]) -> bool {
    let finite = qpos.iter().chain(qvel).all(|v| v.is_finite());
    let z = qpos[2];
    !(finite && z >= HEALTHY_Z.0 && z <= HEALTHY_Z.1)
}

/// Ant-Dir: the Ant rewarded for its velocity along its task's direction.
#[derive(Debug)]
pub struct AntDir {
    sim: Sim,
    task: usize,
    angles: [f64; NUM_TASKS],
    torso: usize,
    obs: Vec<f32>,
    elapsed: usize,
    scratch_qpos: Vec<f64>,
    scratch_qvel: Vec<f64>,
}

impl AntDir {
    /// Makes the environment on `model` (the loaded `ant.xml`) and `task`, reset with seed 0.
    pub fn new(model: MjModel, task: usize) -> Result<Self, EnvError> {
        MujocoEnv::AntDir.check_task(task)?;
        let sim = Sim::new(model, FRAME_SKIP, MujocoEnv::AntDir.model_file())?;
        let torso = sim.body_id("torso")?;
        let (nq, nv) = (sim.nq(), sim.nv());
        let mut env = Self {
            sim,
            task,
            angles: task_angles(),
            torso,
            obs: vec![0.0; MujocoEnv::AntDir.obs_dim()],
            elapsed: 0,
            scratch_qpos: vec![0.0; nq],
            scratch_qvel: vec![0.0; nv],
        };
        env.reset(0);
        Ok(env)
    }

    fn write_obs(&mut self) {
        let values = self.sim.qpos()[2..].iter().chain(self.sim.qvel());
        for (o, &v) in self.obs.iter_mut().zip(values) {
            *o = v as f32;
        }
    }
}

impl Env for AntDir {
    fn name(&self) -> MujocoEnv {
        MujocoEnv::AntDir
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
        MujocoEnv::AntDir.check_task(task)?;
        self.task = task;
        Ok(())
    }
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError> {
        MujocoEnv::AntDir.check_task(task)?;
        Ok(TaskParams::Angle {
            angle: self.angles[task],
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
        check_state(MujocoEnv::AntDir, qpos, qvel, self.sim.nq(), self.sim.nv())?;
        self.sim.set_state(qpos, qvel);
        self.elapsed = 0;
        self.write_obs();
        Ok(&self.obs)
    }
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError> {
        check_action(MujocoEnv::AntDir, action)?;
        let before = self.sim.body_xpos(self.torso);
        self.sim.step(action);
        self.sim.rne_post_constraint();
        let after = self.sim.body_xpos(self.torso);
        let dt = self.sim.dt();
        let v_xy = [(after[0] - before[0]) / dt, (after[1] - before[1]) / dt];
        let reward = reward(self.angles[self.task], v_xy, action, self.sim.cfrc_ext());
        let terminated = terminated(self.sim.qpos(), self.sim.qvel());
        self.elapsed += 1;
        self.write_obs();
        Ok(StepResult {
            obs: &self.obs,
            reward,
            terminated,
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
    fn angles_are_fixed_and_in_range() {
        let a = task_angles();
        assert_eq!(a, task_angles());
        assert!(a.iter().all(|&t| (0.0..2.0 * PI).contains(&t)));
        // Spread over the circle, not all equal.
        let (lo, hi) = a
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &t| (l.min(t), h.max(t)));
        assert!(hi - lo > PI);
    }

    #[test]
    fn split() {
        let s = MujocoEnv::AntDir.split();
        assert_eq!(s.test, vec![6, 17, 23, 30, 41]);
        assert_eq!(s.train.len(), 45);
        assert!(s.train.iter().all(|t| !s.test.contains(t)));
    }

    #[test]
    fn contact_cost_clips_each_entry() {
        let mut f = vec![[0.0; 6]; 3];
        f[1] = [5.0, -5.0, 0.5, 0.0, 0.0, 0.0]; // clipped: 1 + 1 + 0.25
        assert!((contact_cost(&f) - 0.0005 * 2.25).abs() < 1e-15);
        assert_eq!(contact_cost(&[[0.0; 6]; 4]), 0.0);
    }

    #[test]
    fn reward_terms() {
        let zero = [[0.0; 6]; 2];
        // Along the task direction: v . (cos, sin).
        assert!((reward(0.0, [2.0, 3.0], &[0.0; 8], &zero) - 3.0).abs() < 1e-12);
        let r = reward(PI / 2.0, [2.0, 3.0], &[0.0; 8], &zero);
        assert!((r - 4.0).abs() < 1e-12);
        // Control cost 0.5 |a|^2 with |a|^2 = 8 * 0.25 = 2.
        assert!((reward(0.0, [0.0, 0.0], &[0.5; 8], &zero) - 0.0).abs() < 1e-12);
        // Contact cost enters with a minus sign.
        let f = [[1.0; 6]; 2];
        assert!((reward(0.0, [0.0, 0.0], &[0.0; 8], &f) - (1.0 - 0.0005 * 12.0)).abs() < 1e-12);
    }

    #[test]
    fn termination_rule() {
        let mut q = [0.0; 15];
        let v = [0.0; 14];
        q[2] = 0.55;
        assert!(!terminated(&q, &v));
        q[2] = 0.2;
        assert!(!terminated(&q, &v));
        q[2] = 1.0;
        assert!(!terminated(&q, &v));
        q[2] = 0.19;
        assert!(terminated(&q, &v));
        q[2] = 1.01;
        assert!(terminated(&q, &v));
        q[2] = 0.5;
        let mut v2 = v;
        v2[3] = f64::NAN;
        assert!(terminated(&q, &v2));
    }
}
