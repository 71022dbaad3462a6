//! The run's CSV logs: the rows of `steps.csv` ([`StepRow`]) and `eval.csv` ([`EvalRow`]),
//! their atomic writing and reading, when a run writes them ([`LogCadence`]) and the rows a
//! resumed run keeps ([`kept_logs`]), checked against the checkpoint's step.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::eval;
use crate::data::format::write_atomic;

/// One logged meta-step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRow {
    /// Meta-step.
    pub step: u64,
    /// Inner value loss before adaptation.
    pub value_inner: f64,
    /// Inner policy loss before adaptation.
    pub policy_inner: f64,
    /// Outer value loss.
    pub value_outer: f64,
    /// Outer policy loss.
    pub policy_outer: f64,
    /// Wall-clock seconds of training since the run started, summed over its processes (a
    /// resumed run continues from the last row it keeps). The only column that differs
    /// between a resumed and an uninterrupted run.
    pub seconds: f64,
}

/// One evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Meta-step.
    pub step: u64,
    /// Mean adapted return over test tasks.
    pub adapted: f64,
    /// Mean unadapted return over test tasks.
    pub unadapted: f64,
    /// Meta-World: adapted success rate over test tasks (empty for the MuJoCo families).
    #[serde(default)]
    pub adapted_success: Option<f64>,
    /// Meta-World: unadapted success rate over test tasks.
    #[serde(default)]
    pub unadapted_success: Option<f64>,
}

impl EvalRow {
    /// The row of an evaluation at `step`.
    pub fn new(step: u64, r: &eval::EvalResult) -> Self {
        EvalRow {
            step,
            adapted: r.adapted,
            unadapted: r.unadapted,
            adapted_success: r.adapted_success,
            unadapted_success: r.unadapted_success,
        }
    }

    /// `" (success rate adapted a, unadapted u)"` on Meta-World, empty otherwise.
    pub fn success_note(&self) -> String {
        match (self.adapted_success, self.unadapted_success) {
            (Some(a), Some(u)) => format!(" (success rate adapted {a:.2}, unadapted {u:.2})"),
            _ => String::new(),
        }
    }
}

/// Reads the rows written by [`write_rows`] (none when the file does not exist).
pub fn read_rows<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    r.deserialize()
        .collect::<Result<_, _>>()
        .with_context(|| format!("parsing {}", path.display()))
}

/// Writes rows as CSV with a header, atomically (temporary file, then rename).
pub fn write_rows<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    write_atomic(path, &w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?)?;
    Ok(())
}

/// When a run writes log rows: `steps.csv` at every multiple of `log_every`, `eval.csv` at
/// step 0, every multiple of `eval_every` and the last step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogCadence {
    /// Meta-steps between rows of `steps.csv`.
    pub log_every: u64,
    /// Meta-steps between rows of `eval.csv`.
    pub eval_every: u64,
    /// The run's last step (always evaluated).
    pub steps: u64,
}

impl LogCadence {
    /// The steps of the `steps.csv` rows a run has written once it reached `start`.
    fn step_rows(self, start: u64) -> impl Iterator<Item = u64> {
        let every = self.log_every.max(1);
        (1..=start / every).map(move |k| k * every)
    }

    /// The steps of the `eval.csv` rows a run has written once it reached `start`.
    fn eval_rows(self, start: u64) -> impl Iterator<Item = u64> {
        let every = self.eval_every.max(1);
        let last = (self.steps <= start && !self.steps.is_multiple_of(every)).then_some(self.steps);
        std::iter::once(0)
            .chain((1..=start / every).map(move |k| k * every))
            .chain(last)
    }
}

/// The rows of `steps.csv` and `eval.csv` in `run_dir` a run starts from: none for a fresh
/// run; for a resumed one, those up to its checkpoint's step `start` (the later ones are
/// logged again, identically). The kept rows must be exactly the ones `cadence` wrote up to
/// `start`, so that the resumed logs equal an uninterrupted run's: a file with a missing,
/// repeated or foreign row is an error that names it. A file that is not there is accepted
/// with a warning (the resumed run then logs only the steps after `start`).
pub fn kept_logs<S: for<'de> Deserialize<'de>>(
    run_dir: &Path,
    start: u64,
    resume: bool,
    cadence: LogCadence,
    step: fn(&S) -> u64,
) -> Result<(Vec<S>, Vec<EvalRow>)> {
    if !resume {
        return Ok((Vec::new(), Vec::new()));
    }
    Ok((
        rows_until(
            &run_dir.join("steps.csv"),
            start,
            step,
            cadence.step_rows(start),
        )?,
        rows_until(
            &run_dir.join("eval.csv"),
            start,
            |r: &EvalRow| r.step,
            cadence.eval_rows(start),
        )?,
    ))
}

/// The rows of a run's CSV up to step `start` (what a resumed run keeps: the logs are written
/// before each checkpoint, so they may hold rows after it, which the resumed run writes
/// again), checked against the steps `expected` of the rows up to `start`.
fn rows_until<T: for<'de> Deserialize<'de>>(
    path: &Path,
    start: u64,
    step: fn(&T) -> u64,
    mut expected: impl Iterator<Item = u64>,
) -> Result<Vec<T>> {
    if !path.exists() {
        eprintln!(
            "warning: {} is missing: the resumed run logs only the steps after {start}",
            path.display()
        );
        return Ok(Vec::new());
    }
    let rows: Vec<T> = read_rows::<T>(path)?
        .into_iter()
        .filter(|r| step(r) <= start)
        .collect();
    let damaged = |what: String| {
        anyhow::anyhow!(
            "{} does not match the checkpoint at step {start}: {what} (the file was edited or \
             damaged); restore it, or remove it to resume without its rows up to step {start}",
            path.display()
        )
    };
    for r in &rows {
        match expected.next() {
            Some(want) if want == step(r) => {}
            Some(want) => {
                return Err(damaged(format!(
                    "a row for step {want} was expected, step {} found",
                    step(r)
                )))
            }
            None => {
                return Err(damaged(format!(
                    "the row for step {} is one too many",
                    step(r)
                )))
            }
        }
    }
    if let Some(want) = expected.next() {
        return Err(damaged(format!("the row for step {want} is missing")));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder with `steps.csv` rows every 10 steps and `eval.csv` rows every 50 up to
    /// step `upto`.
    fn logged_run(name: &str, upto: u64) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("macaw-kept-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let steps: Vec<StepRow> = (1..=upto / 10)
            .map(|k| StepRow {
                step: 10 * k,
                value_inner: 1.0,
                policy_inner: 2.0,
                value_outer: 3.0,
                policy_outer: 4.0,
                seconds: k as f64,
            })
            .collect();
        let evals: Vec<EvalRow> = (0..=upto / 50)
            .map(|k| EvalRow {
                step: 50 * k,
                adapted: -1.0,
                unadapted: -2.0,
                adapted_success: None,
                unadapted_success: None,
            })
            .collect();
        write_rows(&dir.join("steps.csv"), &steps).unwrap();
        write_rows(&dir.join("eval.csv"), &evals).unwrap();
        dir
    }

    const CADENCE: LogCadence = LogCadence {
        log_every: 10,
        eval_every: 50,
        steps: 200,
    };

    fn kept(dir: &Path, start: u64) -> Result<(Vec<StepRow>, Vec<EvalRow>)> {
        kept_logs(dir, start, true, CADENCE, |r: &StepRow| r.step)
    }

    /// A resume keeps exactly the rows up to its checkpoint, also when the logs run past it.
    #[test]
    fn kept_logs_are_the_rows_up_to_the_checkpoint() {
        let dir = logged_run("ok", 150);
        let (s, e) = kept(&dir, 100).unwrap();
        assert_eq!(
            s.iter().map(|r| r.step).collect::<Vec<_>>(),
            (1..=10).map(|k| 10 * k).collect::<Vec<_>>()
        );
        assert_eq!(
            e.iter().map(|r| r.step).collect::<Vec<_>>(),
            vec![0, 50, 100]
        );
        // The last step is evaluated even off the cadence.
        let c = LogCadence {
            steps: 120,
            ..CADENCE
        };
        assert_eq!(c.eval_rows(120).collect::<Vec<_>>(), vec![0, 50, 100, 120]);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A log with a row missing, repeated or off the cadence is an error naming the file,
    /// not a resumed log with a hole.
    #[test]
    fn damaged_logs_are_refused_on_resume() {
        for (edit, needle) in [
            (
                "20,1.0,2.0,3.0,4.0,2.0\n",
                "a row for step 20 was expected, step 30 found",
            ),
            (
                "100,1.0,2.0,3.0,4.0,10.0\n",
                "the row for step 100 is missing",
            ),
        ] {
            let dir = logged_run("missing", 100);
            let p = dir.join("steps.csv");
            let text = std::fs::read_to_string(&p).unwrap();
            let cut = text.replacen(edit, "", 1);
            assert_ne!(cut, text, "{edit}");
            std::fs::write(&p, cut).unwrap();
            let err = format!("{:#}", kept(&dir, 100).unwrap_err());
            assert!(
                err.contains("steps.csv does not match the checkpoint at step 100")
                    && err.contains(needle),
                "{err}"
            );
            std::fs::remove_dir_all(&dir).ok();
        }
        let dir = logged_run("repeated", 100);
        let p = dir.join("eval.csv");
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("100,-1.0,-2.0,,\n");
        std::fs::write(&p, text).unwrap();
        let err = format!("{:#}", kept(&dir, 100).unwrap_err());
        assert!(
            err.contains("eval.csv") && err.contains("the row for step 100 is one too many"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A removed log resumes, without its earlier rows.
    #[test]
    fn a_removed_log_resumes_without_its_rows() {
        let dir = logged_run("removed", 100);
        std::fs::remove_file(dir.join("eval.csv")).unwrap();
        let (s, e) = kept(&dir, 100).unwrap();
        assert_eq!((s.len(), e.len()), (10, 0));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// An `eval.csv` written before the success columns existed still resumes.
    #[test]
    fn eval_rows_without_success_columns_read_back() {
        let dir = std::env::temp_dir().join(format!("macaw-evalrows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let old = dir.join("old.csv");
        std::fs::write(&old, "step,adapted,unadapted\n0,-1.5,-2.5\n").unwrap();
        let rows: Vec<EvalRow> = read_rows(&old).unwrap();
        assert_eq!(rows[0].adapted_success, None);
        assert_eq!(rows[0].unadapted, -2.5);
        let new = dir.join("new.csv");
        let mut row = rows[0].clone();
        row.adapted_success = Some(0.4);
        write_rows(&new, &[rows[0].clone(), row.clone()]).unwrap();
        assert_eq!(
            read_rows::<EvalRow>(&new).unwrap(),
            vec![rows[0].clone(), row]
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
