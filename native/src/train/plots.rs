//! The run's PNG curves: `losses.png` (the outer losses) and `returns.png` (the mean test
//! return of each evaluation).

use std::path::Path;

use anyhow::Result;

use super::{EvalRow, StepRow};
use crate::plot::{line_chart, Series};

/// One curve of rows: `(step, value)` per row.
pub fn series<T>(name: &str, rows: &[T], step: fn(&T) -> u64, value: fn(&T) -> f64) -> Series {
    Series {
        name: name.into(),
        points: rows.iter().map(|r| (step(r) as f64, value(r))).collect(),
    }
}

/// `returns.png`: the mean test return of each evaluation, `adapted` and `unadapted` named
/// as the learner calls them.
pub fn returns_chart(
    run_dir: &Path,
    evals: &[EvalRow],
    x_label: &str,
    adapted: &str,
    unadapted: &str,
) -> Result<()> {
    let step = |r: &EvalRow| r.step;
    line_chart(
        &run_dir.join("returns.png"),
        "mean return on the test tasks",
        x_label,
        "return",
        &[
            series(adapted, evals, step, |r| r.adapted),
            series(unadapted, evals, step, |r| r.unadapted),
        ],
    )
}

/// `losses.png` and `returns.png` of a meta-training run (no loss curve before the first
/// logged step).
pub(super) fn plots(run_dir: &Path, steps: &[StepRow], evals: &[EvalRow]) -> Result<()> {
    if !steps.is_empty() {
        let step = |r: &StepRow| r.step;
        line_chart(
            &run_dir.join("losses.png"),
            "outer losses",
            "meta-step",
            "loss",
            &[
                series("value (outer)", steps, step, |r| r.value_outer),
                series("policy AWR (outer)", steps, step, |r| r.policy_outer),
            ],
        )?;
    }
    returns_chart(run_dir, evals, "meta-step", "adapted", "unadapted")
}
