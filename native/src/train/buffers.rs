//! The offline data of a run's tasks: read from the data folder, with a message that says how
//! to collect what is missing, and cut into the adaptation window of the configuration.

use std::path::Path;

use anyhow::{bail, Result};
use macaw_core::batch::TaskBuffer;

use super::TrainConfig;
use crate::data::format::{read_task_file, task_path, TaskData};
use crate::envs::EnvName;

/// Loads the data of `tasks`, with a message that says how to make missing data.
pub fn load_task_data(data_dir: &Path, env: EnvName, tasks: &[usize]) -> Result<Vec<TaskData>> {
    tasks
        .iter()
        .map(|&t| {
            let path = task_path(data_dir, env, t);
            if !path.exists() {
                bail!(
                    "no offline data for {env} task {t} at {}: collect it with `cargo run -p native --release -- collect --env {env}`",
                    path.display()
                );
            }
            Ok(read_task_file(&path, env, t)?)
        })
        .collect()
}

/// Loads the buffers of `tasks`, with a message that says how to make missing data.
pub fn load_buffers(data_dir: &Path, env: EnvName, tasks: &[usize]) -> Result<Vec<TaskBuffer>> {
    Ok(load_task_data(data_dir, env, tasks)?
        .into_iter()
        .map(|d| d.buffer)
        .collect())
}

/// The whole buffers of `tasks` and the adaptation buffers (the window of each, or the
/// whole buffer).
pub fn load_split_buffers(
    config: &TrainConfig,
    tasks: &[usize],
) -> Result<(Vec<TaskBuffer>, Vec<TaskBuffer>)> {
    let env = config.env_name()?;
    let data = load_task_data(&config.data_dir, env, tasks)?;
    let adapt = data
        .iter()
        .zip(tasks)
        .map(|(d, t)| {
            let b = match config.adaptation_window {
                Some(w) => d.window(w.window()),
                None => d.buffer.clone(),
            };
            anyhow::ensure!(
                !b.is_empty(),
                "the adaptation window of task {t} holds no transitions"
            );
            Ok(b)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((data.into_iter().map(|d| d.buffer).collect(), adapt))
}
