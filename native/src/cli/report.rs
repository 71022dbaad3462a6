//! `native report`: the README's results table from the run summaries under `results/`
//! ([`crate::report`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::report::{report_command, ReportMode};

/// Arguments of `native report`.
#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Folder of run summaries (`<name>/run.json`, `eval.json`, `eval.csv`, ...; written
    /// by scripts/save-run.py).
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// The file holding the generated table between its marker lines.
    #[arg(long, default_value = "README.md")]
    pub readme: PathBuf,
    /// Fail when the README's table differs from the generated one.
    #[arg(long, conflicts_with = "write")]
    pub check: bool,
    /// Rewrite the README's table and `results/figures/<family>.png`.
    #[arg(long)]
    pub write: bool,
}

/// `native report`.
pub fn run(a: &ReportArgs) -> Result<()> {
    let mode = match (a.check, a.write) {
        (true, _) => ReportMode::Check,
        (_, true) => ReportMode::Write,
        _ => ReportMode::Print,
    };
    report_command(&a.results, &a.readme, mode)
}
