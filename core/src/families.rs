//! The numbers that define the Cheetah task families, kept here because more than one crate
//! needs them: native's MuJoCo environments (`native::envs::cheetah`) are built from them, and
//! the web package hands them to the demo page (`taskFamilies()`), which simulates the same
//! tasks with MuJoCo's WebAssembly build. With one definition the page cannot drift from the
//! environments it is tested against. The physics itself stays outside the core.
//!
//! The point-goal family the page also draws is [`crate::synthetic::PointGoal`].

/// Steps per episode of the MuJoCo families (Cheetah-Dir, Cheetah-Vel, Ant-Dir,
/// Walker-Params); episodes end by time only.
pub const EPISODE_LEN: usize = 200;

/// Cheetah-Dir and Cheetah-Vel on gym's HalfCheetah model (`half_cheetah.xml`, timestep 0.01).
pub mod cheetah {
    /// Observation size: qpos[1..9] (8, all but the x position), qvel (9) and the torso's
    /// position (3).
    pub const OBS_DIM: usize = 20;
    /// Action size: the six joint torques.
    pub const ACT_DIM: usize = 6;
    /// Physics steps per environment step (dt = 0.05).
    pub const FRAME_SKIP: usize = 5;
    /// Weight of |a|^2 in the reward (gym's 0.5 * 1e-1).
    pub const CTRL_COST: f64 = 0.05;
    /// Half-width of the uniform noise added to `qpos0` at reset.
    pub const RESET_QPOS_NOISE: f64 = 0.1;
    /// Standard deviation of the Gaussian velocities drawn at reset.
    pub const RESET_QVEL_STD: f64 = 0.1;

    /// Cheetah-Vel's number of tasks (goal velocities).
    pub const NUM_VEL_TASKS: usize = 40;
    /// Cheetah-Vel's held-out test tasks; the other 35 are for training.
    pub const VEL_TEST: [usize; 5] = [2, 7, 15, 23, 26];
    /// The spacing of Cheetah-Vel's goal velocities: task `i` has goal `VEL_GOAL_STEP * (i + 1)`.
    pub const VEL_GOAL_STEP: f64 = 0.075;

    /// Cheetah-Dir's number of tasks: forward and backward (both train and test).
    pub const NUM_DIR_TASKS: usize = 2;

    /// Goal velocity of Cheetah-Vel task `task`.
    pub fn goal_velocity(task: usize) -> f64 {
        VEL_GOAL_STEP * (task + 1) as f64
    }

    /// Direction of Cheetah-Dir task `task`: +1 forward (task 0), -1 backward (task 1).
    pub fn direction(task: usize) -> f64 {
        if task == 0 {
            1.0
        } else {
            -1.0
        }
    }
}
