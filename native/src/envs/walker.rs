//! Walker-Params (from the `rand_param_envs` package the reference imports) on the classic
//! gym Walker2d model (`walker2d.xml`: RK4, timestep 0.004; frame skip 4, dt 0.016, the
//! timing of the `rand_param_envs` commit the reference pins: a 200-step episode is 3.2 s).
//!
//! - Observation (17): qpos[1..9] (8) and clip(qvel, -10, 10) (9).
//! - Reward: (x_after - x_before) / dt + 1 - 0.001 |a|^2, x = `qpos[0]`.
//! - Terminates unless 0.8 < height < 2 and -1 < angle < 1 (height = `qpos[1]`,
//!   angle = `qpos[2]`).
//! - Reset noise: qpos and qvel + U(-0.005, 0.005).
//! - 50 tasks; each multiplies, element-wise, the base model's body mass (per body) and
//!   body inertia (per element) by 1.5^U(-3, 3), dof damping (per dof) by 1.3^U(-3, 3) and
//!   geom friction (per element) by 1.5^U(-3, 3). As in `rand_param_envs` the world body and
//!   the floor are included and nothing is recomputed after writing the values (no
//!   `mj_setConst`). The multipliers are drawn task by task, in that order, from a ChaCha8
//!   generator seeded with [`TASK_SEED`]; test tasks {2, 12, 15, 39, 43}.

use mujoco_rs::prelude::MjModel;
use rand::Rng;

use super::{
    check_action, check_state, rng, sum_sq, Env, EnvError, MujocoEnv, PhysicsScales, StepResult,
    TaskParams, EPISODE_LEN,
};
use crate::mujoco::Sim;

/// Number of Walker-Params tasks (parameter sets).
pub const NUM_TASKS: usize = 50;
/// Held-out task ids; the other 45 are the train tasks.
pub const TEST_TASKS: [usize; 5] = [2, 12, 15, 39, 43];
/// Seed of the generator that draws the 50 parameter sets.
pub const TASK_SEED: u64 = 0x03a1_4e12;
/// log-scale limit: multipliers are base^U(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT).
pub const LOG_SCALE_LIMIT: f64 = 3.0;
/// Base of the body mass multipliers.
pub const MASS_BASE: f64 = 1.5;
/// Base of the body inertia multipliers.
pub const INERTIA_BASE: f64 = 1.5;
/// Base of the dof damping multipliers.
pub const DAMPING_BASE: f64 = 1.3;
/// Base of the geom friction multipliers.
pub const FRICTION_BASE: f64 = 1.5;
/// Weight of the control cost, per unit of |a|^2.
pub const CTRL_COST: f64 = 1e-3;
/// Reward added every step.
pub const ALIVE_BONUS: f64 = 1.0;
/// Bound on the velocities in the observation: each is clipped to [-10, 10].
pub const QVEL_CLIP: f64 = 10.0;
/// Heights (`qpos[1]`) strictly between which the episode goes on.
pub const HEALTHY_HEIGHT: (f64, f64) = (0.8, 2.0);
/// Torso angles (`qpos[2]`, radians) strictly between which the episode goes on.
pub const HEALTHY_ANGLE: (f64, f64) = (-1.0, 1.0);
/// Half-width of the uniform noise added to `qpos` and making up `qvel` at reset.
pub const RESET_NOISE: f64 = 0.005;
/// Physics steps per environment step (`rand_param_envs` hard-codes 4).
pub const FRAME_SKIP: usize = 4;

/// The 50 parameter sets for a model with `nbody` bodies, `nv` dofs and `ngeom` geoms.
pub fn task_scales(nbody: usize, nv: usize, ngeom: usize) -> Vec<PhysicsScales> {
    let mut rng = rng(TASK_SEED);
    let mut draw = |base: f64| base.powf(rng.random_range(-LOG_SCALE_LIMIT..LOG_SCALE_LIMIT));
    (0..NUM_TASKS)
        .map(|_| PhysicsScales {
            body_mass: (0..nbody).map(|_| draw(MASS_BASE)).collect(),
            body_inertia: (0..nbody)
                .map(|_| std::array::from_fn(|_| draw(INERTIA_BASE)))
                .collect(),
            dof_damping: (0..nv).map(|_| draw(DAMPING_BASE)).collect(),
            geom_friction: (0..ngeom)
                .map(|_| std::array::from_fn(|_| draw(FRICTION_BASE)))
                .collect(),
        })
        .collect()
}

/// The Walker reward.
pub fn reward(x_before: f64, x_after: f64, dt: f64, action: &[f32]) -> f64 {
    (x_after - x_before) / dt + ALIVE_BONUS - CTRL_COST * sum_sq(action)
}

/// Whether the episode ends in this state.
pub fn terminated(qpos: &[f64]) -> bool {
    let (height, angle) = (qpos[1], qpos[2]);
    !(height > HEALTHY_HEIGHT.0
        && height < HEALTHY_HEIGHT.1
        && angle > HEALTHY_ANGLE.0
        && angle < HEALTHY_ANGLE.1)
}

/// The model parameters that the tasks scale, as loaded.
#[derive(Clone, Debug)]
struct BaseParams {
    body_mass: Vec<f64>,
    body_inertia: Vec<[f64; 3]>,
    dof_damping: Vec<f64>,
    geom_friction: Vec<[f64; 3]>,
}

/// Walker-Params: the Walker2d rewarded for forward velocity, with its task's physics.
#[derive(Debug)]
pub struct WalkerParams {
    sim: Sim,
    task: usize,
    base: BaseParams,
    scales: Vec<PhysicsScales>,
    obs: Vec<f32>,
    elapsed: usize,
    scratch_qpos: Vec<f64>,
    scratch_qvel: Vec<f64>,
}

impl WalkerParams {
    /// Makes the environment on `model` (the loaded `walker2d.xml`, whose parameters are the
    /// base the tasks scale) with `task`'s parameters written in, reset with seed 0.
    pub fn new(model: MjModel, task: usize) -> Result<Self, EnvError> {
        MujocoEnv::WalkerParams.check_task(task)?;
        let base = BaseParams {
            body_mass: model.body_mass().to_vec(),
            body_inertia: model.body_inertia().to_vec(),
            dof_damping: model.dof_damping().to_vec(),
            geom_friction: model.geom_friction().to_vec(),
        };
        let scales = task_scales(
            base.body_mass.len(),
            base.dof_damping.len(),
            base.geom_friction.len(),
        );
        let sim = Sim::new(model, FRAME_SKIP, MujocoEnv::WalkerParams.model_file())?;
        let (nq, nv) = (sim.nq(), sim.nv());
        let mut env = Self {
            sim,
            task,
            base,
            scales,
            obs: vec![0.0; MujocoEnv::WalkerParams.obs_dim()],
            elapsed: 0,
            scratch_qpos: vec![0.0; nq],
            scratch_qvel: vec![0.0; nv],
        };
        env.apply_task();
        env.reset(0);
        Ok(env)
    }

    /// Writes base * scale of the current task into the model.
    fn apply_task(&mut self) {
        let s = &self.scales[self.task];
        let b = &self.base;
        let m = self.sim.model_values_mut();
        for ((v, &base), &k) in m
            .body_mass_mut()
            .iter_mut()
            .zip(&b.body_mass)
            .zip(&s.body_mass)
        {
            *v = base * k;
        }
        for ((v, base), k) in m
            .body_inertia_mut()
            .iter_mut()
            .zip(&b.body_inertia)
            .zip(&s.body_inertia)
        {
            for i in 0..3 {
                v[i] = base[i] * k[i];
            }
        }
        for ((v, &base), &k) in m
            .dof_damping_mut()
            .iter_mut()
            .zip(&b.dof_damping)
            .zip(&s.dof_damping)
        {
            *v = base * k;
        }
        for ((v, base), k) in m
            .geom_friction_mut()
            .iter_mut()
            .zip(&b.geom_friction)
            .zip(&s.geom_friction)
        {
            for i in 0..3 {
                v[i] = base[i] * k[i];
            }
        }
    }

    fn write_obs(&mut self) {
        let qpos = &self.sim.qpos()[1..];
        let qvel = self.sim.qvel();
        let (o_pos, o_vel) = self.obs.split_at_mut(qpos.len());
        for (o, &v) in o_pos.iter_mut().zip(qpos) {
            *o = v as f32;
        }
        for (o, &v) in o_vel.iter_mut().zip(qvel) {
            *o = v.clamp(-QVEL_CLIP, QVEL_CLIP) as f32;
        }
    }
}

impl Env for WalkerParams {
    fn name(&self) -> MujocoEnv {
        MujocoEnv::WalkerParams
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
        MujocoEnv::WalkerParams.check_task(task)?;
        self.task = task;
        self.apply_task();
        Ok(())
    }
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError> {
        MujocoEnv::WalkerParams.check_task(task)?;
        Ok(TaskParams::Physics(self.scales[task].clone()))
    }
    fn reset(&mut self, seed: u64) -> &[f32] {
        let mut rng = rng(seed);
        for (q, &q0) in self.scratch_qpos.iter_mut().zip(self.sim.qpos0()) {
            *q = q0 + rng.random_range(-RESET_NOISE..RESET_NOISE);
        }
        for v in self.scratch_qvel.iter_mut() {
            *v = rng.random_range(-RESET_NOISE..RESET_NOISE);
        }
        self.sim.set_state(&self.scratch_qpos, &self.scratch_qvel);
        self.elapsed = 0;
        self.write_obs();
        &self.obs
    }
    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<&[f32], EnvError> {
        check_state(
            MujocoEnv::WalkerParams,
            qpos,
            qvel,
            self.sim.nq(),
            self.sim.nv(),
        )?;
        self.sim.set_state(qpos, qvel);
        self.elapsed = 0;
        self.write_obs();
        Ok(&self.obs)
    }
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError> {
        check_action(MujocoEnv::WalkerParams, action)?;
        let x_before = self.sim.qpos()[0];
        self.sim.step(action);
        let reward = reward(x_before, self.sim.qpos()[0], self.sim.dt(), action);
        let terminated = terminated(self.sim.qpos());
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
    fn scales_are_fixed_and_in_range() {
        let s = task_scales(8, 9, 8);
        assert_eq!(s.len(), NUM_TASKS);
        assert_eq!(s, task_scales(8, 9, 8));
        let lim = |base: f64, k: f64| k >= base.powf(-3.0) && k <= base.powf(3.0);
        for t in &s {
            assert_eq!(t.body_mass.len(), 8);
            assert_eq!(t.body_inertia.len(), 8);
            assert_eq!(t.dof_damping.len(), 9);
            assert_eq!(t.geom_friction.len(), 8);
            assert!(t.body_mass.iter().all(|&k| lim(1.5, k)));
            assert!(t.body_inertia.iter().flatten().all(|&k| lim(1.5, k)));
            assert!(t.dof_damping.iter().all(|&k| lim(1.3, k)));
            assert!(t.geom_friction.iter().flatten().all(|&k| lim(1.5, k)));
        }
        // Different tasks differ.
        assert_ne!(s[0].body_mass, s[1].body_mass);
        // The log-multipliers spread over most of (-3, 3).
        let logs: Vec<f64> = s
            .iter()
            .flat_map(|t| t.body_mass.iter().map(|k| k.ln() / 1.5f64.ln()))
            .collect();
        let (lo, hi) = logs
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(lo < -2.5 && hi > 2.5, "{lo} {hi}");
    }

    #[test]
    fn reward_terms() {
        // 0.1 m in dt 0.01 -> 10 m/s; alive 1; |a|^2 = 6 -> cost 0.006.
        let r = reward(1.0, 1.1, 0.01, &[1.0; 6]);
        assert!((r - (10.0 + 1.0 - 0.006)).abs() < 1e-9);
        assert!((reward(0.0, 0.0, 0.01, &[0.0; 6]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn termination_rule() {
        let mut q = [0.0; 9];
        q[1] = 1.25;
        assert!(!terminated(&q));
        q[1] = 0.8;
        assert!(terminated(&q));
        q[1] = 0.81;
        assert!(!terminated(&q));
        q[1] = 2.0;
        assert!(terminated(&q));
        q[1] = 1.25;
        q[2] = 1.0;
        assert!(terminated(&q));
        q[2] = -0.99;
        assert!(!terminated(&q));
        q[2] = -1.0;
        assert!(terminated(&q));
        q[2] = f64::NAN;
        assert!(terminated(&q));
    }

    #[test]
    fn split() {
        let s = MujocoEnv::WalkerParams.split();
        assert_eq!(s.test, vec![2, 12, 15, 39, 43]);
        assert_eq!(s.train.len(), 45);
    }
}
