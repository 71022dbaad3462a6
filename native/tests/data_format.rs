//! The task data file: round trip, derived fields from hand-made trajectories (time limit and
//! termination), windows, typed errors for bad input, atomic writes.

use std::path::{Path, PathBuf};

use macaw_core::batch::Trajectory;
use macaw_core::tensor_file::TensorFile;
use native::data::format::{parse_task_data, task_data_bytes, write_atomic};
use native::data::{
    read_task_data, read_task_data_for, read_task_file, write_task_data, DataError, DataMeta,
    TaskData, Window,
};
use native::EnvName;

const GAMMA: f64 = 0.9;

fn traj(len: usize, first_reward: f32, terminated: bool) -> Trajectory {
    let o = EnvName::CheetahVel.obs_dim();
    let a = EnvName::CheetahVel.act_dim();
    Trajectory {
        obs: (0..len).map(|t| vec![first_reward + t as f32; o]).collect(),
        actions: (0..len).map(|t| vec![t as f32 / 10.0; a]).collect(),
        rewards: (0..len).map(|t| first_reward + t as f32).collect(),
        last_obs: vec![-1.0 - first_reward; o],
        terminated,
    }
}

/// Three trajectories: 3 steps cut by the time limit, 2 steps terminated, 4 steps.
fn sample() -> TaskData {
    let mut meta = DataMeta::new(EnvName::CheetahVel, 3, GAMMA, "sac", "per-task", 7);
    meta.task_params = Some(native::TaskParams::Velocity { goal_velocity: 0.3 });
    let mut d = TaskData::new(meta);
    d.push(&traj(3, 1.0, false), &[0, 1, 2]).unwrap();
    d.push(&traj(2, 10.0, true), &[3, 4]).unwrap();
    d.push(&traj(4, 100.0, false), &[5, 6, 7, 8]).unwrap();
    d
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("macaw-data-format-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn close(a: f32, b: f64) -> bool {
    (f64::from(a) - b).abs() < 1e-4 * (1.0 + b.abs())
}

#[test]
fn derived_fields_of_hand_made_trajectories() {
    let d = read_back(&sample(), "derived.safetensors");
    let b = &d.buffer;
    assert_eq!(b.len(), 9);
    assert_eq!(d.episode, vec![0, 0, 0, 1, 1, 2, 2, 2, 2]);
    assert_eq!(d.train_step, (0..9).collect::<Vec<u64>>());
    // Trajectory 0 (rewards 1, 2, 3; time limit): returns and discounts gamma^(L - t).
    let g = GAMMA;
    let want = [1.0 + g * 2.0 + g * g * 3.0, 2.0 + g * 3.0, 3.0];
    for (t, &w) in want.iter().enumerate() {
        assert!(
            close(b.mc_return[t], w),
            "mc_return[{t}] = {}",
            b.mc_return[t]
        );
        assert!(close(b.terminal_discount[t], g.powi(3 - t as i32)));
        assert_eq!(b.terminals[t], 0.0);
    }
    // Trajectory 1 (rewards 10, 11; terminated): no bootstrap, terminal flag on the last step.
    assert!(close(b.mc_return[3], 10.0 + g * 11.0));
    assert!(close(b.mc_return[4], 11.0));
    assert_eq!(&b.terminal_discount[3..5], &[0.0, 0.0]);
    assert_eq!(&b.terminals[3..5], &[0.0, 1.0]);
    // Terminal observations are each trajectory's last observation.
    let o = b.obs_dim;
    assert!(b.terminal_obs[..3 * o].iter().all(|&x| x == -2.0));
    assert!(b.terminal_obs[3 * o..5 * o].iter().all(|&x| x == -11.0));
    assert!(b.terminal_obs[5 * o..].iter().all(|&x| x == -101.0));
    // next_obs: the following observation inside a trajectory, s_L at its end.
    assert!(b.next_obs[..o].iter().all(|&x| x == 2.0));
    assert!(b.next_obs[2 * o..3 * o].iter().all(|&x| x == -2.0));
    assert_eq!(d.trajectory_returns(), vec![6.0, 21.0, 406.0]);
}

fn read_back(d: &TaskData, name: &str) -> TaskData {
    let path = tmp(name);
    write_task_data(&path, d).unwrap();
    let back = read_task_data(&path).unwrap();
    assert_eq!(&back, d, "round trip changes nothing");
    back
}

#[test]
fn windows_cut_whole_trajectories() {
    let d = sample();
    let first = d.window(Window::First(1));
    assert_eq!(first.rewards, vec![1.0, 2.0, 3.0]);
    let last = d.window(Window::Last(2));
    assert_eq!(last.len(), 6);
    assert_eq!(last.rewards[0], 10.0);
    assert_eq!(last.mc_return, d.buffer.mc_return[3..].to_vec());
    let middle = d.window(Window::Middle(1));
    assert_eq!(middle.rewards, vec![10.0, 11.0]);
    assert_eq!(middle.terminal_discount, vec![0.0, 0.0]);
    assert_eq!(d.window(Window::First(100)), d.buffer);
    assert_eq!(d.window(Window::Last(0)).len(), 0);
}

fn with_tensor(d: &TaskData, name: &str, shape: Vec<usize>, data: Vec<f32>) -> Vec<u8> {
    let mut f = TensorFile::from_bytes(&task_data_bytes(d).unwrap()).unwrap();
    f.insert(name, shape, data);
    // Sealed again, so that the reader's own checks are reached (an unsealed change is a
    // checksum error: `reliability.rs`, `a_flipped_bit_in_a_data_file_is_an_error_naming_it`).
    macaw_core::checkpoint::seal(&mut f);
    f.to_bytes()
}

fn parse(bytes: &[u8]) -> Result<TaskData, DataError> {
    parse_task_data(Path::new("x.safetensors"), bytes)
}

#[test]
fn bad_input_gives_typed_errors() {
    let d = sample();
    let n = d.len();
    // Wrong shape.
    let e = parse(&with_tensor(&d, "obs", vec![n, 19], vec![0.0; n * 19])).unwrap_err();
    assert!(
        matches!(&e, DataError::Shape { name, expected, .. } if name == "obs" && expected == &vec![n, 20]),
        "{e}"
    );
    // NaN and infinity.
    let mut r = d.buffer.rewards.clone();
    r[4] = f32::NAN;
    let e = parse(&with_tensor(&d, "rewards", vec![n], r)).unwrap_err();
    assert!(
        matches!(&e, DataError::NonFinite { name, index: 4, .. } if name == "rewards"),
        "{e}"
    );
    let mut m = d.buffer.mc_return.clone();
    m[0] = f32::INFINITY;
    assert!(matches!(
        parse(&with_tensor(&d, "mc_return", vec![n], m)),
        Err(DataError::NonFinite { .. })
    ));
    // Truncated file.
    let bytes = task_data_bytes(&d).unwrap();
    for cut in [bytes.len() - 1, bytes.len() / 2, 7] {
        let e = parse(&bytes[..cut]).unwrap_err();
        assert!(matches!(e, DataError::Format { .. }), "cut {cut}: {e}");
    }
    // Missing tensor.
    let mut f = TensorFile::from_bytes(&bytes).unwrap();
    f.tensors.remove("terminal_obs");
    macaw_core::checkpoint::seal(&mut f);
    assert!(
        matches!(parse(&f.to_bytes()), Err(DataError::MissingTensor { name, .. }) if name == "terminal_obs")
    );
    // Episode ids with a gap, non-integer train steps.
    let mut ep: Vec<f32> = d.episode.iter().map(|&e| e as f32).collect();
    ep[8] = 5.0;
    assert!(matches!(
        parse(&with_tensor(&d, "episode", vec![n], ep)),
        Err(DataError::Invalid { .. })
    ));
    assert!(matches!(
        parse(&with_tensor(&d, "train_step", vec![n], vec![0.5; n])),
        Err(DataError::Invalid { .. })
    ));
    // Metadata: missing, other version, other env, env of other sizes.
    let mut f = TensorFile::from_bytes(&bytes).unwrap();
    f.metadata.clear();
    assert!(matches!(
        parse(&f.to_bytes()),
        Err(DataError::Metadata { .. })
    ));
    let mut d2 = d.clone();
    d2.meta.format_version = 2;
    assert!(matches!(
        parse(&task_data_bytes(&d2).unwrap()),
        Err(DataError::Version { found: 2, .. })
    ));
    let mut d3 = d.clone();
    d3.meta.env = "ant-dir".into();
    assert!(matches!(
        parse(&task_data_bytes(&d3).unwrap()),
        Err(DataError::Metadata { .. })
    ));
    // Mismatched env for the caller.
    let path = tmp("env.safetensors");
    write_task_data(&path, &d).unwrap();
    assert!(read_task_data_for(&path, EnvName::CheetahVel).is_ok());
    let e = read_task_data_for(&path, EnvName::CheetahDir).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::EnvMismatch {
                expected: EnvName::CheetahDir,
                ..
            }
        ),
        "{e}"
    );
    // A file of another task under this task's name.
    let own = d.meta.task;
    assert!(read_task_file(&path, EnvName::CheetahVel, own).is_ok());
    let e = read_task_file(&path, EnvName::CheetahVel, own + 1).unwrap_err();
    assert!(
        matches!(e, DataError::TaskMismatch { expected, found, .. } if expected == own + 1 && found == own),
        "{e}"
    );
    // A missing file.
    assert!(matches!(
        read_task_data(&tmp("nope.safetensors")),
        Err(DataError::Io { .. })
    ));
    // Too large a train step for f32 is refused when writing.
    let mut d4 = d.clone();
    d4.train_step[0] = 1 << 24;
    assert!(write_task_data(&tmp("big.safetensors"), &d4).is_err());
}

#[test]
fn writes_are_atomic() {
    // A folder of its own: the other tests of this binary write (atomically, through
    // temporary files) into the shared one at the same time.
    let folder = tmp("atomic");
    std::fs::create_dir_all(&folder).unwrap();
    let path = folder.join("atomic.safetensors");
    write_task_data(&path, &sample()).unwrap();
    // A failed write (the target is a directory) leaves neither a temporary file nor damage.
    let dir = folder.join("a-dir");
    std::fs::create_dir_all(&dir).unwrap();
    assert!(write_atomic(&dir, b"x").is_err());
    let names: Vec<String> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    assert_eq!(read_task_data(&path).unwrap(), sample());
}
