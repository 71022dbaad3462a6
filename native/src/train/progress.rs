//! The progress bar of a run's steps.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar over a run's `len` steps from `start` (hidden when `quiet`).
pub fn step_bar(quiet: bool, len: u64, start: u64) -> Result<ProgressBar> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len}  {per_sec}  eta {eta}  {msg}")
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    bar.set_position(start);
    Ok(bar)
}
