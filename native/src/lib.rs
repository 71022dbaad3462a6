//! `native`: everything of macaw that needs an operating system. So far: the MuJoCo task
//! families of MACAW (Cheetah-Dir, Cheetah-Vel, Ant-Dir, Walker-Params), batched stepping,
//! rollout recording and the environment benchmark. See native/README.md.

pub mod args;
pub mod bench;
pub mod data;
pub mod envs;
pub mod fewshot;
pub mod limits;
pub mod mujoco;
pub mod output;
pub mod pearl;
pub mod plot;
pub mod record;
pub mod report;
pub mod train;

pub use envs::{Env, EnvError, EnvName, StepResult, TaskParams, TaskSplit, EPISODE_LEN};
