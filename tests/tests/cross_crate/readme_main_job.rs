//! The README's main job runs: the `cargo run -p native` commands of its section "The main
//! job" (`meta-train`, then `eval`), each run through `native`'s command layer as written,
//! with the flags that shrink it to a smoke run appended: the smoke preset, tiny data of four
//! Cheetah-Vel tasks collected by `native collect`, and temporary folders. The run folder and
//! the export the README describes must be there afterwards.

use std::path::{Path, PathBuf};

use native::cli::{self, Cli};

use super::readme_commands::{cargo_run, native_args, root, sh_lines_of};

/// The `native` arguments (after `--`) of the `cargo run -p native` commands in the README
/// section under `heading`, in order.
fn native_commands_of_section(heading: &str) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let start = text
        .find(&format!("\n{heading}\n"))
        .unwrap_or_else(|| panic!("README.md has no section {heading:?}"));
    let body = &text[start + heading.len() + 2..];
    let section = &body[..body.find("\n## ").unwrap_or(body.len())];
    sh_lines_of(section)
        .into_iter()
        .filter_map(|(_, line)| cargo_run(&line))
        .filter_map(|words| native_args(&words).map(<[String]>::to_vec))
        .collect()
}

/// Runs one `native` command line in this process, as the binary's `main` does.
fn run_native(args: &[String]) {
    let argv = std::iter::once("native".to_string()).chain(args.iter().cloned());
    let parsed = Cli::try_from_args(argv).unwrap_or_else(|e| panic!("{args:?}: {e}"));
    if let Err(e) = cli::run(parsed) {
        panic!("native {}: {e:#}", args.join(" "));
    }
}

fn strings(words: &[&str]) -> Vec<String> {
    words.iter().map(|w| w.to_string()).collect()
}

fn path_arg(p: &Path) -> String {
    p.to_str().expect("a UTF-8 temporary path").to_string()
}

#[test]
fn the_readmes_main_job_runs_at_smoke_size() {
    let commands = native_commands_of_section("## The main job");
    let subcommands: Vec<&str> = commands
        .iter()
        .map(|c| c.first().map_or("", String::as_str))
        .collect();
    assert_eq!(
        subcommands,
        ["meta-train", "eval"],
        "the main job's commands: {commands:?}"
    );
    let tmp: PathBuf =
        std::env::temp_dir().join(format!("macaw-readme-job-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let (data, run) = (tmp.join("data"), tmp.join("run"));

    // The data the main job would collect first, for four of its tasks and few steps.
    run_native(&strings(&[
        "collect",
        "--env",
        "cheetah-vel",
        "--tasks",
        "0,1,2,7",
        "--steps",
        "400",
        "--out",
        &path_arg(&data),
    ]));

    let mut meta_train = commands[0].clone();
    meta_train.extend(strings(&[
        "--preset",
        "smoke",
        "--data",
        &path_arg(&data),
        "--train-tasks",
        "0,1",
        "--test-tasks",
        "2,7",
        "--run",
        &path_arg(&run),
    ]));
    run_native(&meta_train);
    for file in [
        "config.json",
        "steps.csv",
        "eval.csv",
        "checkpoint.safetensors",
    ] {
        assert!(run.join(file).is_file(), "the run folder has no {file}");
    }
    let model = run.join("export").join("model.safetensors");
    assert!(model.is_file(), "no exported model at {}", model.display());
    for task in [2, 7] {
        let batch = run
            .join("export/batches")
            .join(format!("task-{task}.safetensors"));
        assert!(batch.is_file(), "no exported batch for test task {task}");
    }
    let steps = std::fs::read_to_string(run.join("steps.csv")).unwrap();
    assert!(
        steps.lines().count() > 1,
        "steps.csv has no meta-step: {steps}"
    );

    let mut eval = commands[1].clone();
    eval.extend(strings(&[
        "--model",
        &path_arg(&model),
        "--data",
        &path_arg(&data),
        "--tasks",
        "2,7",
        "--rollouts",
        "1",
    ]));
    run_native(&eval);
    let _ = std::fs::remove_dir_all(&tmp);
}
