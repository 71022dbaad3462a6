//! The MACAW task families on MuJoCo: Cheetah-Dir, Cheetah-Vel (and its out-of-distribution
//! split), Ant-Dir and Walker-Params; and Meta-World ML45, whose environments run in Python
//! workers ([`metaworld`]).
//!
//! [`EnvName`] is the name users give a family; [`EnvName::family`] says how it runs: on
//! MuJoCo here ([`MujocoEnv`]) or in Meta-World's workers.
//!
//! Every MuJoCo family implements [`Env`]: tasks are numbered `0..num_tasks()`, [`Env::split`]
//! gives the train/test task ids, [`Env::reset`] starts an episode from a seed,
//! [`Env::step`] advances one environment step (frame skip physics steps) and reports the
//! reward and whether the episode ended (`terminated` by the family's rule or `truncated`
//! after [`EPISODE_LEN`] steps). Stepping after the end is allowed (the physics goes on, as
//! in a gym environment without wrappers); the caller decides when to reset.
//!
//! Observations are f32 (what the networks use); states, rewards and all physics are f64.
//! `step` does no heap allocation.

pub mod ant;
pub mod cheetah;
pub mod episodes;
pub mod metaworld;
pub mod walker;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::mujoco::{self, MujocoError};

pub use ant::AntDir;
pub use cheetah::Cheetah;
pub use walker::WalkerParams;

/// Steps per episode in all MuJoCo families (defined in the core, which the demo page reads
/// it from).
pub use macaw_core::families::EPISODE_LEN;

/// The task families: the name users give (`--env`, `config.json`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnvName {
    /// Cheetah-Dir: run forwards or backwards ([`Cheetah`]).
    CheetahDir,
    /// Cheetah-Vel: run at one of 40 goal velocities ([`Cheetah`]).
    CheetahVel,
    /// Cheetah-Vel with the out-of-distribution split of the paper's appendix C.2.
    CheetahVelOod,
    /// Ant-Dir: walk in one of 50 planar directions ([`AntDir`]).
    AntDir,
    /// Walker-Params: walk forwards under one of 50 sets of physics parameters
    /// ([`WalkerParams`]).
    WalkerParams,
    /// Meta-World ML45 (appendix C.3), through the `metaworld` package ([`metaworld`]).
    #[serde(rename = "metaworld-ml45")]
    MetaWorldMl45,
}

/// The families simulated here on MuJoCo: those [`make`] builds and [`Env`] implements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MujocoEnv {
    /// Cheetah-Dir ([`Cheetah`]).
    CheetahDir,
    /// Cheetah-Vel ([`Cheetah`]).
    CheetahVel,
    /// Cheetah-Vel with the out-of-distribution split of the paper's appendix C.2.
    CheetahVelOod,
    /// Ant-Dir ([`AntDir`]).
    AntDir,
    /// Walker-Params ([`WalkerParams`]).
    WalkerParams,
}

/// How a family's environments run; the places that differ between the two
/// ([`episodes::make`], evaluation) match on it rather than on a family's name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// Simulated here on MuJoCo ([`make`] builds them).
    Mujoco(MujocoEnv),
    /// Stepped by Python workers ([`metaworld`]).
    MetaWorld,
}

impl EnvName {
    /// Every family.
    pub const ALL: [EnvName; 6] = [
        EnvName::CheetahDir,
        EnvName::CheetahVel,
        EnvName::CheetahVelOod,
        EnvName::AntDir,
        EnvName::WalkerParams,
        EnvName::MetaWorldMl45,
    ];

    /// How this family's environments run: the one place that maps a name to its family.
    pub fn family(self) -> Family {
        match self {
            EnvName::CheetahDir => Family::Mujoco(MujocoEnv::CheetahDir),
            EnvName::CheetahVel => Family::Mujoco(MujocoEnv::CheetahVel),
            EnvName::CheetahVelOod => Family::Mujoco(MujocoEnv::CheetahVelOod),
            EnvName::AntDir => Family::Mujoco(MujocoEnv::AntDir),
            EnvName::WalkerParams => Family::Mujoco(MujocoEnv::WalkerParams),
            EnvName::MetaWorldMl45 => Family::MetaWorld,
        }
    }

    /// The MuJoCo family of this name, or [`EnvError::NotMujoco`] for Meta-World.
    pub fn mujoco(self) -> Result<MujocoEnv, EnvError> {
        match self.family() {
            Family::Mujoco(m) => Ok(m),
            Family::MetaWorld => Err(EnvError::NotMujoco(self)),
        }
    }

    /// Steps per episode: [`EPISODE_LEN`], Meta-World's 150.
    pub fn episode_len(self) -> usize {
        match self.family() {
            Family::Mujoco(_) => EPISODE_LEN,
            Family::MetaWorld => metaworld::EPISODE_LEN,
        }
    }

    /// The name as users write it (`--env`, `config.json`).
    pub fn as_str(self) -> &'static str {
        match self {
            EnvName::CheetahDir => "cheetah-dir",
            EnvName::CheetahVel => "cheetah-vel",
            EnvName::CheetahVelOod => "cheetah-vel-ood",
            EnvName::AntDir => "ant-dir",
            EnvName::WalkerParams => "walker-params",
            EnvName::MetaWorldMl45 => "metaworld-ml45",
        }
    }

    /// The family whose offline data this family uses: Cheetah-Vel-OOD shares the 40
    /// Cheetah-Vel goals, so it reads `data/cheetah-vel/`.
    pub fn data_env(self) -> EnvName {
        match self {
            EnvName::CheetahVelOod => EnvName::CheetahVel,
            e => e,
        }
    }

    /// Length of an observation.
    pub fn obs_dim(self) -> usize {
        match self.family() {
            Family::Mujoco(m) => m.obs_dim(),
            Family::MetaWorld => metaworld::OBS_DIM,
        }
    }

    /// Length of an action.
    pub fn act_dim(self) -> usize {
        match self.family() {
            Family::Mujoco(m) => m.act_dim(),
            Family::MetaWorld => metaworld::ACT_DIM,
        }
    }

    /// Number of tasks (ids `0..num_tasks()`).
    pub fn num_tasks(self) -> usize {
        match self.family() {
            Family::Mujoco(m) => m.num_tasks(),
            Family::MetaWorld => metaworld::TRAIN_CLASSES + metaworld::TEST_CLASSES,
        }
    }

    /// The train/test task ids (see the family modules for where they come from).
    pub fn split(self) -> TaskSplit {
        match self.family() {
            Family::Mujoco(m) => m.split(),
            Family::MetaWorld => metaworld::split(),
        }
    }

    /// Checks a task id against this family's task count.
    pub fn check_task(self, task: usize) -> Result<(), EnvError> {
        if task < self.num_tasks() {
            Ok(())
        } else {
            Err(EnvError::UnknownTask {
                env: self,
                task,
                count: self.num_tasks(),
            })
        }
    }
}

impl MujocoEnv {
    /// Every MuJoCo family.
    pub const ALL: [MujocoEnv; 5] = [
        MujocoEnv::CheetahDir,
        MujocoEnv::CheetahVel,
        MujocoEnv::CheetahVelOod,
        MujocoEnv::AntDir,
        MujocoEnv::WalkerParams,
    ];

    /// The name as users write it.
    pub fn as_str(self) -> &'static str {
        EnvName::from(self).as_str()
    }

    /// The MJCF file in `models/mjcf`.
    pub fn model_file(self) -> &'static str {
        match self {
            MujocoEnv::CheetahDir | MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod => {
                "half_cheetah.xml"
            }
            MujocoEnv::AntDir => "ant.xml",
            MujocoEnv::WalkerParams => "walker2d.xml",
        }
    }

    /// Length of an observation.
    pub fn obs_dim(self) -> usize {
        match self {
            MujocoEnv::CheetahDir | MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod => {
                cheetah::OBS_DIM
            }
            MujocoEnv::AntDir => 27,
            MujocoEnv::WalkerParams => 17,
        }
    }

    /// Length of an action.
    pub fn act_dim(self) -> usize {
        match self {
            MujocoEnv::CheetahDir | MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod => {
                cheetah::ACT_DIM
            }
            MujocoEnv::AntDir => 8,
            MujocoEnv::WalkerParams => 6,
        }
    }

    /// Physics steps per environment step: 5, except Walker-Params' 4 (with its timestep
    /// of 0.004, as the reference's `rand_param_envs`).
    pub fn frame_skip(self) -> usize {
        match self {
            MujocoEnv::WalkerParams => walker::FRAME_SKIP,
            _ => 5,
        }
    }

    /// Number of tasks (ids `0..num_tasks()`).
    pub fn num_tasks(self) -> usize {
        match self {
            MujocoEnv::CheetahDir => cheetah::NUM_DIR_TASKS,
            MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod => cheetah::NUM_VEL_TASKS,
            MujocoEnv::AntDir => ant::NUM_TASKS,
            MujocoEnv::WalkerParams => walker::NUM_TASKS,
        }
    }

    /// The train/test task ids (see the family modules for where they come from).
    pub fn split(self) -> TaskSplit {
        match self {
            MujocoEnv::CheetahDir => TaskSplit {
                train: vec![0, 1],
                test: vec![0, 1],
            },
            MujocoEnv::CheetahVel => {
                TaskSplit::complement(cheetah::NUM_VEL_TASKS, &cheetah::VEL_TEST)
            }
            MujocoEnv::CheetahVelOod => TaskSplit {
                train: cheetah::OOD_TRAIN.collect(),
                test: cheetah::OOD_TEST.collect(),
            },
            MujocoEnv::AntDir => TaskSplit::complement(ant::NUM_TASKS, &ant::TEST_TASKS),
            MujocoEnv::WalkerParams => {
                TaskSplit::complement(walker::NUM_TASKS, &walker::TEST_TASKS)
            }
        }
    }

    /// Checks a task id against this family's task count.
    pub fn check_task(self, task: usize) -> Result<(), EnvError> {
        EnvName::from(self).check_task(task)
    }
}

impl From<MujocoEnv> for EnvName {
    fn from(m: MujocoEnv) -> Self {
        match m {
            MujocoEnv::CheetahDir => EnvName::CheetahDir,
            MujocoEnv::CheetahVel => EnvName::CheetahVel,
            MujocoEnv::CheetahVelOod => EnvName::CheetahVelOod,
            MujocoEnv::AntDir => EnvName::AntDir,
            MujocoEnv::WalkerParams => EnvName::WalkerParams,
        }
    }
}

impl fmt::Display for EnvName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for MujocoEnv {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for EnvName {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvName::ALL
            .into_iter()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| EnvError::UnknownEnv(s.to_string()))
    }
}

/// Task ids for meta-training and for evaluation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskSplit {
    /// Task ids whose offline data meta-training uses.
    pub train: Vec<usize>,
    /// Held-out task ids that evaluation adapts to.
    pub test: Vec<usize>,
}

impl TaskSplit {
    /// `test` as given, `train` = every other id in `0..n`.
    fn complement(n: usize, test: &[usize]) -> Self {
        TaskSplit {
            train: (0..n).filter(|t| !test.contains(t)).collect(),
            test: test.to_vec(),
        }
    }
}

/// What distinguishes one task of a family from another.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TaskParams {
    /// Cheetah-Dir: reward d * v_x.
    Direction {
        /// +1 (forwards, task 0) or -1 (backwards, task 1).
        direction: f64,
    },
    /// Cheetah-Vel: reward -|v_x - goal_velocity|.
    Velocity {
        /// Target forward velocity v_x, 0.075 (i + 1) for task i.
        goal_velocity: f64,
    },
    /// Ant-Dir: reward v_xy . (cos angle, sin angle).
    Angle {
        /// Walking direction in the x-y plane, radians in [0, 2 pi).
        angle: f64,
    },
    /// Walker-Params: element-wise multipliers of the model's parameters.
    Physics(PhysicsScales),
    /// Meta-World: one manipulation class (its setups vary from episode to episode).
    Class {
        /// The class's task id in ML45's order (`0..45` train, `45..50` test).
        index: usize,
        /// The class's Meta-World name (e.g. `door-lock-v3`).
        name: String,
    },
}

/// Multipliers applied element-wise to the base model's parameters (Walker-Params).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhysicsScales {
    /// Per body (incl. the world body): 1.5^U(-3, 3).
    pub body_mass: Vec<f64>,
    /// Per body and diagonal element: 1.5^U(-3, 3).
    pub body_inertia: Vec<[f64; 3]>,
    /// Per dof: 1.3^U(-3, 3).
    pub dof_damping: Vec<f64>,
    /// Per geom (incl. the floor) and element (slide, spin, roll): 1.5^U(-3, 3).
    pub geom_friction: Vec<[f64; 3]>,
}

/// Errors from the environments.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A family name that [`EnvName`] does not know.
    #[error(
        "unknown environment '{0}' (known: cheetah-dir, cheetah-vel, cheetah-vel-ood, \
         ant-dir, walker-params, metaworld-ml45)"
    )]
    UnknownEnv(String),
    /// A task id outside the family's `0..count`.
    #[error("{env} has no task {task}: its tasks are 0..{count}")]
    UnknownTask {
        /// The family.
        env: EnvName,
        /// The id given.
        task: usize,
        /// The family's number of tasks.
        count: usize,
    },
    /// An action (or a batch of actions) of the wrong length.
    #[error("{env} takes actions of length {expected}, got {got}")]
    ActionLength {
        /// The family.
        env: EnvName,
        /// The length the family (or batch) takes.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// An action entry that is NaN or infinite.
    #[error("action entry {index} is {value}; actions must be finite numbers")]
    NonFiniteAction {
        /// Position of the entry in the action.
        index: usize,
        /// The entry's value.
        value: f32,
    },
    /// A `qpos` or `qvel` given to [`Env::set_state`] of the wrong length.
    #[error("{what} has length {got}, {env} needs {expected}")]
    StateLength {
        /// The family.
        env: EnvName,
        /// Which vector: `"qpos"` or `"qvel"`.
        what: &'static str,
        /// The model's `nq` or `nv`.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A `qpos` or `qvel` entry given to [`Env::set_state`] that is NaN or infinite.
    #[error("{what} entry {index} is {value}; states must be finite numbers")]
    NonFiniteState {
        /// Which vector: `"qpos"` or `"qvel"`.
        what: &'static str,
        /// Position of the entry in the vector.
        index: usize,
        /// The entry's value.
        value: f64,
    },
    /// A batch of environments misused or broken (empty, mixed families, wrong number of
    /// seeds, a worker thread that could not start or panicked).
    #[error("{0}")]
    Batch(String),
    /// Loading or simulating the MuJoCo model failed.
    #[error(transparent)]
    Mujoco(#[from] MujocoError),
    /// The Meta-World workers failed.
    #[error(transparent)]
    MetaWorld(#[from] metaworld::MetaWorldError),
    /// A family that runs in Meta-World's workers where a MuJoCo family is needed.
    #[error(
        "{0} is not simulated here on MuJoCo: its environments run in Python workers \
         (native::envs::metaworld)"
    )]
    NotMujoco(EnvName),
}

/// Result of one environment step; `obs` is the observation after the step.
#[derive(Debug)]
pub struct StepResult<'a> {
    /// The observation after the step (the environment's own buffer).
    pub obs: &'a [f32],
    /// The step's reward.
    pub reward: f64,
    /// The family's termination rule fired (Ant-Dir, Walker-Params).
    pub terminated: bool,
    /// The episode reached [`EPISODE_LEN`] steps.
    pub truncated: bool,
}

impl StepResult<'_> {
    /// Whether the episode ended, by termination or truncation.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One task family on one simulation.
pub trait Env: Send {
    /// The family.
    fn name(&self) -> MujocoEnv;
    /// Number of tasks of the family (ids `0..num_tasks()`).
    fn num_tasks(&self) -> usize {
        self.name().num_tasks()
    }
    /// The family's train/test task ids.
    fn split(&self) -> TaskSplit {
        self.name().split()
    }
    /// Length of an observation.
    fn obs_dim(&self) -> usize {
        self.name().obs_dim()
    }
    /// Length of an action.
    fn act_dim(&self) -> usize {
        self.name().act_dim()
    }
    /// Seconds per environment step (timestep * frame skip).
    fn dt(&self) -> f64;
    /// The model's physics timestep.
    fn timestep(&self) -> f64;
    /// The MuJoCo model as the current task has it.
    fn model(&self) -> &mujoco_rs::prelude::MjModel;
    /// Length of `qpos` (MuJoCo's `nq`, generalised position coordinates).
    fn nq(&self) -> usize;
    /// Length of `qvel` (MuJoCo's `nv`, degrees of freedom).
    fn nv(&self) -> usize;
    /// The current task id.
    fn task(&self) -> usize;
    /// Switches to another task (takes effect at once; reset to start a fresh episode).
    fn set_task(&mut self, task: usize) -> Result<(), EnvError>;
    /// The parameters of a task id.
    fn task_params_of(&self, task: usize) -> Result<TaskParams, EnvError>;
    /// The parameters of the current task.
    fn task_params(&self) -> TaskParams {
        self.task_params_of(self.task())
            .expect("the current task id is always valid")
    }
    /// Starts an episode: the model's initial state plus the family's reset noise, drawn
    /// from a generator seeded with `seed` (same seed, same start).
    fn reset(&mut self, seed: u64) -> &[f32];
    /// Starts an episode from a given state (`mj_resetData`, write, `mj_forward`).
    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<&[f32], EnvError>;
    /// One environment step. Actions outside [-1, 1] are clamped by the actuators' control
    /// range; the control cost uses the action as given (as gym does).
    fn step(&mut self, action: &[f32]) -> Result<StepResult<'_>, EnvError>;
    /// The current observation (as the last reset, `set_state` or step left it).
    fn observation(&self) -> &[f32];
    /// The current generalised positions (length [`Env::nq`]).
    fn qpos(&self) -> &[f64];
    /// The current generalised velocities (length [`Env::nv`]).
    fn qvel(&self) -> &[f64];
    /// Steps since the last reset.
    fn elapsed_steps(&self) -> usize;
}

/// Checks an action's length and finiteness, without allocating.
pub(crate) fn check_action(env: MujocoEnv, action: &[f32]) -> Result<(), EnvError> {
    if action.len() != env.act_dim() {
        return Err(EnvError::ActionLength {
            env: env.into(),
            expected: env.act_dim(),
            got: action.len(),
        });
    }
    if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
        return Err(EnvError::NonFiniteAction { index, value });
    }
    Ok(())
}

/// Checks a state given to `set_state`.
pub(crate) fn check_state(
    env: MujocoEnv,
    qpos: &[f64],
    qvel: &[f64],
    nq: usize,
    nv: usize,
) -> Result<(), EnvError> {
    for (what, values, expected) in [("qpos", qpos, nq), ("qvel", qvel, nv)] {
        if values.len() != expected {
            return Err(EnvError::StateLength {
                env: env.into(),
                what,
                expected,
                got: values.len(),
            });
        }
        if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::NonFiniteState { what, index, value });
        }
    }
    Ok(())
}

/// Sum of squares (control costs).
pub(crate) fn sum_sq(a: &[f32]) -> f64 {
    a.iter().map(|&x| f64::from(x) * f64::from(x)).sum()
}

/// Loads a family's model from `models_dir` and makes an environment on `task`.
pub fn make(name: MujocoEnv, models_dir: &Path, task: usize) -> Result<Box<dyn Env>, EnvError> {
    name.check_task(task)?;
    let model = mujoco::load_model(&models_dir.join(name.model_file()))?;
    make_from_model(name, model, task)
}

/// Makes an environment on an already loaded model (e.g. a clone, for batches).
pub fn make_from_model(
    name: MujocoEnv,
    model: mujoco_rs::prelude::MjModel,
    task: usize,
) -> Result<Box<dyn Env>, EnvError> {
    name.check_task(task)?;
    Ok(match name {
        MujocoEnv::CheetahDir | MujocoEnv::CheetahVel | MujocoEnv::CheetahVelOod => {
            Box::new(Cheetah::new(name, model, task)?)
        }
        MujocoEnv::AntDir => Box::new(AntDir::new(model, task)?),
        MujocoEnv::WalkerParams => Box::new(WalkerParams::new(model, task)?),
    })
}

/// Seeded generator used for reset noise and task sampling.
pub(crate) fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}
