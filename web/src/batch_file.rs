//! Adaptation batch files: one task's transitions in a safetensors file (f32), so a page can
//! fetch a batch as one file. Two layouts are read:
//!
//! - a single task: `obs` `[n, obs]`, `actions` `[n, act]`, `mc_return` `[n]`,
//!   `terminal_obs` `[n, obs]`, `terminal_discount` `[n]` (what [`write`] produces);
//! - a conformance batch file of `macaw_core::conformance` (`inner.obs` `[T, n, obs]`, ...):
//!   the inner batch of task `task`.
//!
//! Other tensors in the file are ignored.

use macaw_core::tensor_file::{HostTensor, TensorFile};
use macaw_core::HostBatch;

use crate::{WebError, WebResult};

use macaw_core::batch::BATCH_FIELDS as FIELDS;

/// Writes one task's batch as a single-task batch file.
pub fn write(batch: &HostBatch) -> Vec<u8> {
    file(batch).to_bytes()
}

/// One task's batch as a [`TensorFile`] (single-task layout), to add more tensors to.
pub fn file(batch: &HostBatch) -> TensorFile {
    batch.to_tensor_file()
}

/// Reads task `task` of a batch file for a model of the given sizes, checking names, shapes
/// and values.
pub fn read(bytes: &[u8], task: usize, obs_dim: usize, act_dim: usize) -> WebResult<HostBatch> {
    let f = TensorFile::from_bytes(bytes).map_err(|e| WebError(format!("batch file: {e}")))?;
    let prefix = if f.tensors.contains_key("obs") {
        ""
    } else if f.tensors.contains_key("inner.obs") {
        "inner."
    } else {
        return Err(WebError::new(
            "batch file has neither `obs` nor `inner.obs`: not a batch file",
        ));
    };
    let widths = [obs_dim, act_dim, 1, obs_dim, 1];
    let mut fields: Vec<Vec<f32>> = Vec::with_capacity(5);
    let mut len = None;
    for (field, width) in FIELDS.iter().zip(widths) {
        let name = format!("{prefix}{field}");
        let t: &HostTensor = f
            .tensors
            .get(&name)
            .ok_or_else(|| WebError(format!("batch file has no tensor {name}")))?;
        // Leading task axis for the conformance layout; the last axis is dropped for width 1.
        let (tasks, n, w) = match (prefix, t.shape.as_slice()) {
            ("", [n]) if width == 1 => (1, *n, 1),
            ("", [n, w]) => (1, *n, *w),
            (_, [tk, n]) if width == 1 && !prefix.is_empty() => (*tk, *n, 1),
            (_, [tk, n, w]) if !prefix.is_empty() => (*tk, *n, *w),
            (_, s) => {
                return Err(WebError(format!(
                    "batch file tensor {name} has shape {s:?}, which is not a batch field"
                )))
            }
        };
        if w != width {
            return Err(WebError(format!(
                "batch file tensor {name} has rows of {w} values, the model expects {width}"
            )));
        }
        if task >= tasks {
            return Err(WebError(format!(
                "batch file holds {tasks} task(s), task {task} was asked for"
            )));
        }
        if *len.get_or_insert(n) != n {
            return Err(WebError(format!(
                "batch file tensor {name} has {n} transitions, other fields differ"
            )));
        }
        let per_task = n * w;
        fields.push(t.data[task * per_task..(task + 1) * per_task].to_vec());
    }
    let mut it = fields.into_iter();
    let mut next = || it.next().expect("five fields");
    let batch = HostBatch {
        obs_dim,
        act_dim,
        len: len.unwrap_or(0),
        obs: next(),
        actions: next(),
        mc_return: next(),
        terminal_obs: next(),
        terminal_discount: next(),
    };
    batch.validate()?;
    Ok(batch)
}
