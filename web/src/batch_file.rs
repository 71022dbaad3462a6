//! Adaptation batch files: one task's transitions in a safetensors file (f32), so a page can
//! fetch a batch as one file. Two layouts are read:
//!
//! - a single task: `obs` `[n, obs]`, `actions` `[n, act]`, `mc_return` `[n]`,
//!   `terminal_obs` `[n, obs]`, `terminal_discount` `[n]` (what [`write()`] produces);
//! - a conformance batch file of `macaw_core::conformance` (`inner.obs` `[T, n, obs]`, ...):
//!   the inner batch of task `task`.
//!
//! Other tensors in the file are ignored.

use macaw_core::tensor_file::TensorFile;
use macaw_core::HostBatch;

use crate::{WebError, WebResult};

/// Writes one task's batch as a single-task batch file.
pub fn write(batch: &HostBatch) -> Vec<u8> {
    file(batch).to_bytes()
}

/// One task's batch as a [`TensorFile`] (single-task layout), to add more tensors to.
pub fn file(batch: &HostBatch) -> TensorFile {
    batch.to_tensor_file()
}

/// Reads task `task` of a batch file for a model of the given sizes, checking names, shapes
/// and values (see [`macaw_core::batch::read_batch_file`]).
pub fn read(bytes: &[u8], task: usize, obs_dim: usize, act_dim: usize) -> WebResult<HostBatch> {
    let f = TensorFile::from_bytes(bytes).map_err(|e| WebError(format!("batch file: {e}")))?;
    Ok(macaw_core::batch::read_batch_file(
        &f, task, obs_dim, act_dim,
    )?)
}
