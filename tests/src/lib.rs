//! # macaw-tests
//!
//! The tests that cross the workspace's crates, in `tests/cross_crate/`: a model `native`
//! exports loads in the web package (`macaw-web`, built natively) and acts there as native's
//! evaluation policy does; the conformance files go from the core through `native
//! conformance` to the web package and back; the family numbers the web package hands the
//! demo page are those of native's environments; the commands the READMEs show parse with
//! `native`'s command line, and the README's main job runs at smoke size. Each crate's own
//! tests stay in the crate.
//!
//! This library holds what those tests share: a tiny exported run ([`tiny_export`]).

#![warn(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use native::envs::EnvName;
use native::mujoco::default_models_dir;
use native::train::{self, TrainConfig};

/// The tiny meta-training run of native's tests: random-action data, a small configuration.
#[path = "../../native/tests/support/tiny_run.rs"]
pub mod tiny_run;

/// A run `native` trained and exported, shared by the tests of one process.
#[derive(Debug)]
pub struct TinyExport {
    /// The run's configuration (Cheetah-Vel, test tasks 2 and 3).
    pub config: TrainConfig,
    /// The export folder: `model.safetensors` and `batches/task-<k>.safetensors`.
    pub dir: PathBuf,
    /// The folder with half_cheetah.xml.
    pub models_dir: PathBuf,
}

impl TinyExport {
    /// The exported model file's bytes.
    pub fn model_bytes(&self) -> Vec<u8> {
        read(&self.dir.join("model.safetensors"))
    }

    /// The exported batch file of test task `task`.
    pub fn batch_bytes(&self, task: usize) -> Vec<u8> {
        read(&self.dir.join(format!("batches/task-{task}.safetensors")))
    }
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Four meta-steps of the tiny run on Cheetah-Vel random-action data (training tasks 0, 1,
/// 3; test tasks 2 and 3), exported with `native::train::export` as `meta-train` exports:
/// made once per test process.
pub fn tiny_export() -> &'static TinyExport {
    static EXPORT: OnceLock<TinyExport> = OnceLock::new();
    EXPORT.get_or_init(|| {
        let data = tiny_run::tmp("cross-data");
        tiny_run::make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
        let mut config = tiny_run::tiny_config(data, 4);
        config.test_tasks = vec![2, 3];
        let models_dir = default_models_dir();
        let run_dir = tiny_run::tmp("cross-run");
        let outcome = train::run(&config, &run_dir, &models_dir, false, true).unwrap();
        let dir = train::default_export_dir(&run_dir);
        train::export(&outcome.model, &config, &dir, config.seed).unwrap();
        TinyExport {
            config,
            dir,
            models_dir,
        }
    })
}
