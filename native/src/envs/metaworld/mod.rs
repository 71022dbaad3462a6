//! Meta-World ML45 (appendix C.3): 45 train and 5 test manipulation classes of the maintained
//! `metaworld` package (3.1.1), stepped by Python workers (see [`pool`]).
//!
//! Task ids follow ML45's class order: `0..45` are the train classes, `45..50` the test
//! classes (bin-picking, box-close, hand-insert, door-lock, door-unlock). Each class has 50
//! randomised setups (goal and object positions) drawn by `metaworld.ML45(seed)` with a
//! fixed seed; an episode names its task, its setup and its reset seed, and lasts
//! [`EPISODE_LEN`] steps. One offline buffer per class, as in the paper, then holds
//! episodes of many setups: the continuous randomisation within a task of appendix C.3.
//!
//! As in ML45, observations hide the goal position (their last three numbers are zero): a
//! task's goal is to be inferred from its rewards. Only the scripted experts see it.
//!
//! The paper used Meta-World v1, whose rewards spanned five orders of magnitude; this uses
//! the current release's (v3) rewards, which lie in [0, 10] per step.

pub mod bench;
pub mod episodes;
pub mod evaluation;
pub mod pool;
pub mod protocol;

use std::path::PathBuf;

pub use pool::{EpisodeStart, MetaWorld, MetaWorldStep, PoolConfig};

use super::TaskSplit;

/// Steps per Meta-World episode (the paper's; the package allows 500).
pub const EPISODE_LEN: usize = 150;
/// Observation size (hand, gripper, two objects' poses, their previous values, the goal).
pub const OBS_DIM: usize = 39;
/// Action size (hand displacement and gripper).
pub const ACT_DIM: usize = 4;
/// Train classes of ML45.
pub const TRAIN_CLASSES: usize = 45;
/// Test classes of ML45.
pub const TEST_CLASSES: usize = 5;
/// The `metaworld` release the workers are checked against.
pub const METAWORLD_VERSION: &str = "3.1.1";
/// Environment variable naming the Python that has `metaworld`.
pub const PYTHON_VAR: &str = "MACAW_METAWORLD_PYTHON";
/// Environment variable: seconds to wait for a worker's answer before giving up on it
/// (default [`DEFAULT_TIMEOUT_S`]).
pub const TIMEOUT_VAR: &str = "MACAW_METAWORLD_TIMEOUT";
/// Seconds a pool waits for an answer by default: far above any step or reset (the first
/// reset of a class builds its environment in about a second).
pub const DEFAULT_TIMEOUT_S: f64 = 120.0;

/// The train and test task ids.
pub fn split() -> TaskSplit {
    TaskSplit {
        train: (0..TRAIN_CLASSES).collect(),
        test: (TRAIN_CLASSES..TRAIN_CLASSES + TEST_CLASSES).collect(),
    }
}

/// `$MACAW_METAWORLD_PYTHON` if set, otherwise the Python of the repository's
/// `.venv-metaworld` (made by `scripts/setup-metaworld.sh`).
pub fn default_python() -> PathBuf {
    match std::env::var_os(PYTHON_VAR) {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-metaworld/bin/python"),
    }
}

/// Errors from the Meta-World workers.
#[derive(Debug, thiserror::Error)]
pub enum MetaWorldError {
    /// The configured Python does not exist.
    #[error(
        "no Python for Meta-World at {}: run scripts/setup-metaworld.sh (it makes \
         .venv-metaworld with metaworld {METAWORLD_VERSION}) or set {PYTHON_VAR} to a Python \
         that has it",
        path.display()
    )]
    PythonMissing {
        /// The pool's configured Python (by default [`default_python`]).
        path: PathBuf,
    },
    /// A worker process could not be started.
    #[error("could not start the Meta-World worker {}: {source}", python.display())]
    Spawn {
        /// The Python it was started with.
        python: PathBuf,
        /// Why starting it failed.
        source: std::io::Error,
    },
    /// A worker exited or closed its pipes.
    #[error("Meta-World worker {worker} stopped ({status}); the end of its stderr:\n{stderr}")]
    WorkerDied {
        /// The worker's index in the pool (from 0).
        worker: usize,
        /// Its exit status, as far as it is known.
        status: String,
        /// The last lines it wrote to stderr.
        stderr: String,
    },
    /// A worker gave no answer within the pool's timeout and was killed.
    #[error(
        "Meta-World worker {worker} (pid {pid}) did not answer within {seconds} s and was \
         stopped (set {TIMEOUT_VAR} to wait longer); the end of its stderr:\n{stderr}"
    )]
    WorkerTimeout {
        /// The worker's index in the pool (from 0).
        worker: usize,
        /// Its process id.
        pid: u32,
        /// The timeout that ran out, in seconds.
        seconds: f64,
        /// The last lines it wrote to stderr.
        stderr: String,
    },
    /// A worker reported an error of its own (a Python exception, e.g. `metaworld` missing).
    #[error("Meta-World worker {worker}: {message}{}", setup_hint(message))]
    Worker {
        /// The worker's index in the pool (from 0).
        worker: usize,
        /// The worker's message.
        message: String,
    },
    /// A worker's answer did not follow the protocol, or disagrees with this build (protocol
    /// version, sizes, class names).
    #[error("Meta-World worker {worker} answered out of protocol: {what}")]
    Protocol {
        /// The worker's index in the pool (from 0).
        worker: usize,
        /// What was wrong with the answer.
        what: String,
    },
    /// The pool was called wrongly (bad configuration, task, setup or buffer lengths).
    #[error("{0}")]
    Usage(String),
}

fn setup_hint(message: &str) -> String {
    if message.starts_with("cannot import metaworld") {
        format!(
            " (run scripts/setup-metaworld.sh, or set {PYTHON_VAR} to a Python with \
             metaworld {METAWORLD_VERSION})"
        )
    } else {
        String::new()
    }
}
