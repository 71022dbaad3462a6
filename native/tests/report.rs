//! `native report`: the README's results table is the one the committed run summaries give,
//! and `--write` / `--check` do what they say on a summary made here.

use std::path::{Path, PathBuf};
use std::process::Command;

fn native() -> Command {
    Command::new(env!("CARGO_BIN_EXE_native"))
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The README's generated table equals what `results/` gives: no number in it lacks its run.
#[test]
fn readme_table_matches_the_committed_results() {
    let out = native()
        .args(["report", "--check", "--results"])
        .arg(repo().join("results"))
        .arg("--readme")
        .arg(repo().join("README.md"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One run summary as scripts/save-run.py writes it.
fn write_summary(dir: &Path, seed: u64, adapted: [f64; 2], unadapted: [f64; 2]) {
    let run = dir.join(format!("cheetah-vel-macaw-seed{seed}"));
    std::fs::create_dir_all(&run).unwrap();
    let mean = |v: [f64; 2]| (v[0] + v[1]) / 2.0;
    let meta = serde_json::json!({
        "family": "cheetah-vel", "method": "macaw", "seed": seed, "steps": 20,
        "commands": ["native meta-train --preset smoke"], "commit": "0000000",
        "machine": "test", "wall_s": 1.0, "cpu_s": 1.0,
        "random_per_task": [-300.0, -300.0], "best_per_task": [-50.0, -100.0],
    });
    std::fs::write(run.join("run.json"), meta.to_string()).unwrap();
    let eval = serde_json::json!({
        "adapted": mean(adapted), "unadapted": mean(unadapted),
        "adapted_per_task": adapted, "unadapted_per_task": unadapted,
    });
    std::fs::write(run.join("eval.json"), eval.to_string()).unwrap();
    std::fs::write(
        run.join("eval.csv"),
        format!(
            "step,adapted,unadapted,adapted_success,unadapted_success\n10,-250,-260,,\n20,{},{},,\n",
            mean(adapted),
            mean(unadapted)
        ),
    )
    .unwrap();
}

#[test]
fn write_then_check_and_a_stale_table_fails() {
    let dir = std::env::temp_dir().join(format!("macaw-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let results = dir.join("results");
    write_summary(&results, 0, [-60.0, -80.0], [-200.0, -300.0]);
    write_summary(&results, 1, [-80.0, -100.0], [-220.0, -280.0]);
    let readme = dir.join("README.md");
    let begin = native::report::BEGIN;
    let end = native::report::END;
    std::fs::write(
        &readme,
        format!("# x\n\n{begin}\n| stale |\n{end}\n\nafter\n"),
    )
    .unwrap();

    let run = |mode: &str| {
        native()
            .args(["report", mode, "--results"])
            .arg(&results)
            .arg("--readme")
            .arg(&readme)
            .output()
            .unwrap()
    };
    let stale = run("--check");
    assert!(!stale.status.success());
    assert!(
        String::from_utf8_lossy(&stale.stderr).contains("report --write"),
        "{}",
        String::from_utf8_lossy(&stale.stderr)
    );

    assert!(run("--write").status.success());
    let text = std::fs::read_to_string(&readme).unwrap();
    // Two seeds: adapted -70 and -90, mean -80 ± 10; the text around the markers is kept.
    assert!(
        text.contains("| cheetah-vel | macaw | 20 | 2 (0, 1) | -80.0 ± 10.0 |"),
        "{text}"
    );
    assert!(
        text.starts_with("# x\n\n") && text.ends_with("\n\nafter\n"),
        "{text}"
    );
    assert!(!text.contains("stale"));
    assert!(results.join("figures/cheetah-vel.png").is_file());
    assert!(run("--check").status.success());

    // A summary whose eval.json lost its per-task returns is an error naming the file.
    std::fs::write(
        results.join("cheetah-vel-macaw-seed1/eval.json"),
        r#"{"adapted": 1.0, "unadapted": 1.0, "adapted_per_task": [], "unadapted_per_task": []}"#,
    )
    .unwrap();
    let broken = run("--check");
    assert!(!broken.status.success());
    let err = String::from_utf8_lossy(&broken.stderr);
    assert!(
        err.contains("cheetah-vel-macaw-seed1") && err.contains("eval.json"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

mod support;

/// `data info --quality --json`: one row per task file with the buffer's best and top-10 %
/// returns (as its trajectories give them) and the random-action return simulated anew.
#[test]
fn data_info_quality_gives_random_and_best_returns() {
    use native::data::format::{read_task_data, task_path};
    use native::data::quality::{random_return, TaskQuality, RANDOM_EPISODES};
    use native::envs::EnvName;
    use native::mujoco::default_models_dir;

    let dir = support::tiny_run::tmp("quality");
    let env = EnvName::CheetahVel;
    support::tiny_run::make_data(&dir, env, &[0, 3]);
    let out = native()
        .args(["data", "info", "--quality", "--json"])
        .arg(dir.join(env.to_string()))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<TaskQuality> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.iter().map(|r| r.task).collect::<Vec<_>>(), [0, 3]);
    for r in &rows {
        let data = read_task_data(&task_path(&dir, env, r.task)).unwrap();
        let returns = data.trajectory_returns();
        let best = returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(r.trajectories, 2);
        assert_eq!(r.best, best);
        // Two trajectories: the top tenth is the best one.
        assert_eq!(r.top10, best);
        let random = random_return(
            &default_models_dir(),
            env.mujoco().unwrap(),
            r.task,
            RANDOM_EPISODES,
        )
        .unwrap();
        assert_eq!(r.random, Some(random));
        assert!(
            random < 0.0,
            "random actions cannot track a velocity: {random}"
        );
    }
    // --json without --quality is a usage error, not a silent table.
    let out = native()
        .args(["data", "info", "--json"])
        .arg(dir.join(env.to_string()))
        .output()
        .unwrap();
    assert!(!out.status.success());
    // The simulation uses --models-dir: a folder without the model files is an error that
    // names it.
    let empty = dir.join("no-models");
    std::fs::create_dir_all(&empty).unwrap();
    let out = native()
        .arg("--models-dir")
        .arg(&empty)
        .args(["data", "info", "--quality"])
        .arg(dir.join(env.to_string()))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-models"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
