//! Meta-training on a task family's offline buffers, with periodic evaluation in MuJoCo,
//! atomic checkpoints and resume, a run folder (resolved config, metrics CSV, PNG learning
//! curves) and the export of the final model with one adaptation batch per test task for the
//! demos. The command `native meta-train` is [`crate::cli::meta_train`].
//!
//! A run folder holds `config.json`, `steps.csv` (losses per logged step), `eval.csv`
//! (returns per evaluation), `checkpoint.safetensors` (model + Adam state),
//! `losses.png` and `returns.png`. Every meta-step draws its task minibatch from a generator
//! seeded by (seed, step), so a resumed run repeats exactly what the uninterrupted run does.
//!
//! What survives a kill at any instant: the CSVs and plots are written before the checkpoint
//! (each file atomically), so the logs always reach at least the checkpoint's step, and a
//! resume drops the rows after it and logs them again: the logs then equal an uninterrupted
//! run's row for row (`seconds` is wall-clock time, summed over the processes of the run).
//! A checkpoint is only written when every parameter and Adam moment is finite; on resume it
//! must pass its checksum and match `config.json` (configuration, sizes, steps). The folder's
//! lock file `lock` keeps a second writer out; temporary files of killed writers are removed.
//!
//! One module per concern, their items re-exported here: the configuration (`config`), the
//! offline data of a run's tasks (`buffers`), the run folder (`run_folder`), the CSV logs
//! (`logs`), the curves (`plots`), the progress bar (`progress`), the loop (`runner`) and the
//! export (`export`); beside them the learners ([`learner`]), evaluation ([`eval`]), online
//! fine-tuning ([`finetune`]) and data-parallel peers ([`peers`]). What the commands around a
//! trained model share is [`crate::tools`].

mod buffers;
mod config;
pub mod eval;
mod export;
pub mod finetune;
pub mod learner;
mod logs;
pub mod peers;
mod plots;
mod progress;
mod run_folder;
mod runner;

pub use buffers::{load_buffers, load_split_buffers, load_task_data};
pub use config::{
    missing_tasks, read_config_file, sparse_split, AdaptWindow, Preset, TrainBackend, TrainConfig,
    Variant, WindowPart,
};
pub use export::{default_export_dir, export, export_dir, export_run, ExportedRun};
pub use logs::{kept_logs, read_rows, write_rows, EvalRow, LogCadence, StepRow};
pub use peers::ScaleOut;
pub use plots::{returns_chart, series};
pub use progress::step_bar;
pub use run_folder::open_run_folder;
pub use runner::{initial_model, run, run_on, run_scaled, run_with_backend, RunOutcome};
