//! `native data info` on a small file, and its one-line error on a truncated one.

use std::process::Command;

use macaw_core::batch::Trajectory;
use native::data::{write_task_data, DataMeta, TaskData};
use native::EnvName;

#[test]
fn data_info_summarises_and_rejects_bad_files() {
    let dir = std::env::temp_dir().join(format!("macaw-data-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut d = TaskData::new(DataMeta::new(
        EnvName::CheetahVel,
        7,
        0.99,
        "td3",
        "per-task",
        1,
    ));
    for k in 0..20 {
        let traj = Trajectory {
            obs: vec![vec![0.0; 20]; 2],
            actions: vec![vec![0.0; 6]; 2],
            rewards: vec![k as f32, k as f32],
            last_obs: vec![0.0; 20],
            terminated: false,
        };
        d.push(&traj, &[2 * k, 2 * k + 1]).unwrap();
    }
    write_task_data(&dir.join("task-7.safetensors"), &d).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_native"))
        .args(["data", "info"])
        .arg(&dir)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    // 20 trajectories of return 0, 2, ..., 38: first tenth mean 1, last tenth mean 37.
    let row = text
        .lines()
        .find(|l| l.starts_with("cheetah-vel"))
        .expect(&text);
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(&cols[..5], &["cheetah-vel", "7", "40", "20", "39"], "{row}");
    assert_eq!(cols[5], "1.0");
    assert_eq!(cols[7], "37.0");
    let bytes = std::fs::read(dir.join("task-7.safetensors")).unwrap();
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_native"))
        .args(["data", "info"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("truncated"));
}
