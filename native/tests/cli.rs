//! The command line: the env commands work and bad input is reported, not crashed on.

use std::path::PathBuf;
use std::process::{Command, Output};

fn native(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_native"))
        .args(args)
        .output()
        .expect("could not run the native binary")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn env_info_lists_every_family() {
    let o = native(&["env-info", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let names: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["env"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "cheetah-dir",
            "cheetah-vel",
            "cheetah-vel-ood",
            "ant-dir",
            "walker-params"
        ]
    );
    let ant = &v[3];
    assert_eq!(ant["obs_dim"], 27);
    assert_eq!(ant["act_dim"], 8);
    assert_eq!(ant["test_tasks"], serde_json::json!([6, 17, 23, 30, 41]));
    let o = native(&["env-info", "--env", "cheetah-vel", "--tasks"]);
    assert!(o.status.success());
    assert!(text(&o).contains("goal_velocity"));
}

#[test]
fn rollout_writes_a_replayable_file() {
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli-rollout.json");
    let _ = std::fs::remove_file(&out);
    let o = native(&[
        "rollout",
        "--env",
        "cheetah-vel",
        "--task",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r = native::record::Rollout::load(&out).unwrap();
    assert_eq!((r.env.as_str(), r.task, r.steps), ("cheetah-vel", 3, 200));
    let o = native(&["replay", "--file", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("largest deviation 0e0"), "{}", text(&o));
}

#[test]
fn bad_arguments_are_clear_errors() {
    let cases: [(&[&str], &str); 4] = [
        (
            &[
                "rollout",
                "--env",
                "hopper",
                "--task",
                "0",
                "--out",
                "/tmp/x.json",
            ],
            "unknown environment 'hopper'",
        ),
        (
            &[
                "rollout",
                "--env",
                "ant-dir",
                "--task",
                "50",
                "--out",
                "/tmp/x.json",
            ],
            "ant-dir has no task 50",
        ),
        (&["--models-dir", "/nonexistent", "env-info"], "not found"),
        (
            &["replay", "--file", "/nonexistent/r.json"],
            "could not read",
        ),
    ];
    for (args, msg) in cases {
        let o = native(args);
        assert!(!o.status.success(), "{args:?} should fail");
        assert_eq!(
            o.status.code(),
            Some(if args[0] == "rollout" && args[2] == "hopper" {
                2
            } else {
                1
            }),
            "{args:?}: {}",
            text(&o)
        );
        assert!(text(&o).contains(msg), "{args:?}: {}", text(&o));
        assert!(!text(&o).contains("panicked"), "{args:?}: {}", text(&o));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.starts_with("error:"), "{args:?}: {stderr}");
    }
}

/// `--help` documents the exit statuses that `bad_arguments_are_clear_errors` checks.
#[test]
fn help_documents_the_exit_statuses() {
    let o = native(&["--help"]);
    assert!(o.status.success(), "{}", text(&o));
    let help = text(&o);
    for s in [
        "Exit status: 0",
        "1 for an error",
        "2 for a command line that does not parse",
    ] {
        assert!(help.contains(s), "{s:?} in:\n{help}");
    }
}
