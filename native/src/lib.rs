//! `native`: everything of macaw that needs an operating system: the MuJoCo task families
//! of MACAW (Cheetah-Dir, Cheetah-Vel, Ant-Dir, Walker-Params) and Meta-World ML45
//! ([`envs`]), rollout recording ([`record`]), the RL agents SAC and TD3 ([`rl`]), offline
//! data ([`data`]), meta-training ([`train`]), Offline PEARL ([`pearl`]), the commands around
//! a trained model ([`tools`]), few-shot classification ([`fewshot`]), the benchmarks
//! ([`bench`](mod@bench)) and the results report ([`report`]). The binary's command layer is
//! [`cli`]: the arguments of every subcommand and the thin functions that run them on these
//! modules. See native/README.md.

#![warn(missing_docs)]

pub mod bench;
pub mod cli;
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
pub mod rl;
pub mod tools;
pub mod train;

pub use envs::{Env, EnvError, EnvName, StepResult, TaskParams, TaskSplit, EPISODE_LEN};
