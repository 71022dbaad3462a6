//! `native bench-envs`: environment steps per second of bare physics, one environment and a
//! batch over all cores ([`crate::bench`]), optionally beside gymnasium's.

use std::path::Path;

use anyhow::{bail, Result};
use clap::Args;
use serde_json::json;

use super::values::env_parser;
use crate::bench::{self, BenchRow};
use crate::envs::EnvName;
use crate::limits;
use crate::mujoco;

/// Arguments of `native bench-envs`.
#[derive(Args, Debug, Clone)]
pub struct BenchEnvsArgs {
    /// Seconds per measurement (finite, positive, at most 3,600).
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    /// Threads for the batch (default: one per core; at most 1,024).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Rounds of each measurement; the best is reported (1 to 100).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Only this family (default: cheetah-vel, ant-dir, walker-params).
    #[arg(long, value_parser = env_parser())]
    pub env: Option<EnvName>,
    /// Also time gymnasium's environments through the .venv-check Python
    /// (scripts/setup-python-check.sh).
    #[arg(long)]
    pub gym: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `native bench-envs`.
pub fn run(dir: &Path, a: &BenchEnvsArgs) -> Result<()> {
    let (seconds, repeat, json) = (a.seconds, a.repeat, a.json);
    limits::positive_finite("--seconds", seconds, limits::MAX_BENCH_SECONDS)?;
    limits::count_usize("--repeat", repeat, limits::MAX_BENCH_REPEAT)?;
    if let Some(t) = a.threads {
        limits::count_usize("--threads", t, limits::MAX_THREADS)?;
    }
    let names = match a.env {
        Some(e) => vec![e.mujoco()?],
        None => bench::FAMILIES.to_vec(),
    };
    let mut rows: Vec<BenchRow> = Vec::new();
    for &name in &names {
        if !json {
            eprintln!("benchmarking {name} ...");
        }
        rows.push(bench::bench_family(name, dir, seconds, a.threads, repeat)?);
    }
    let gym_rows = if a.gym {
        Some(run_gym_bench(seconds, repeat)?)
    } else {
        None
    };
    let machine = json!({
        "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "mujoco": mujoco::linked_version(),
    });
    if json {
        let v = json!({ "machine": machine, "native": rows, "gymnasium": gym_rows });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "environment steps per second (frame skip 5, random actions, best of {} x {} s, {} cores, MuJoCo {})",
        repeat,
        seconds,
        machine["cores"],
        mujoco::linked_version()
    );
    println!(
        "{:<14} {:>12} {:>12} {:>9} {:>16} {:>9}",
        "env", "bare physics", "single env", "x bare", "batched", "x single"
    );
    for r in &rows {
        println!(
            "{:<14} {:>12.0} {:>12.0} {:>9.2} {:>16} {:>9.2}",
            r.env,
            r.bare_physics,
            r.single_env,
            r.single_vs_bare,
            format!("{:.0} ({}x{})", r.batched, r.batch_envs, r.threads),
            r.batched_vs_single
        );
    }
    if let Some(g) = gym_rows {
        println!("gymnasium (Python, same machine):");
        for (k, v) in g.as_object().into_iter().flatten() {
            if !v.is_object() {
                continue;
            }
            println!(
                "{:<14} env {:>8.0}   bare mj_step {:>8.0}",
                k,
                v["env"].as_f64().unwrap_or(f64::NAN),
                v["bare"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}

/// Times gymnasium with the check venv's Python (native/tests/python/gym_bench.py).
fn run_gym_bench(seconds: f64, repeat: usize) -> Result<serde_json::Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = root.join(".venv-check/bin/python");
    if !python.is_file() {
        bail!(
            "{} not found: run scripts/setup-python-check.sh first (or leave out --gym)",
            python.display()
        );
    }
    let script = root.join("native/tests/python/gym_bench.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg("--seconds")
        .arg(seconds.to_string())
        .arg("--repeat")
        .arg(repeat.to_string())
        .output()?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}
