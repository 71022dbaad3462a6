//! Import of the MACAW authors' HDF5 buffers (feature `hdf5`): the test writes small files
//! in their layout (each trajectory stored last step first, LZF-compressed as h5py writes
//! them), imports them and checks the trajectories come back in time order with the derived
//! fields of `TaskBuffer::push`; then bad files, each with its error message.
#![cfg(feature = "hdf5")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard};

use hdf5_metno as h5;
use native::data::format::read_task_data_for;
use native::data::hdf5_import::{import_hdf5, read_authors_buffer, IMPORT_ALGO};
use native::EnvName;

const GAMMA: f64 = 0.99;

/// Taken by every test: libhdf5 opens files without close-on-exec and locks them, so a
/// child process that one test spawns while another has a file open inherits the lock and
/// the next write of that file fails ("unable to lock file"). The tests take milliseconds.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("macaw-data-hdf5-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One trajectory in time order: states s_0..s_L, actions, rewards, the `done` of its last
/// step.
struct Traj {
    states: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    rewards: Vec<f32>,
    done: bool,
}

fn traj(k: usize, len: usize, obs: usize, act: usize, done: bool) -> Traj {
    let v = |t: usize, j: usize, scale: f32| ((k * 1000 + t * 10 + j) as f32) * scale;
    Traj {
        states: (0..=len)
            .map(|t| (0..obs).map(|j| v(t, j, 0.01)).collect())
            .collect(),
        actions: (0..len)
            .map(|t| (0..act).map(|j| (v(t, j, 1.0) % 7.0) / 7.0 - 0.5).collect())
            .collect(),
        rewards: (0..len).map(|t| (k + 1) as f32 - 0.25 * t as f32).collect(),
        done,
    }
}

/// The datasets of an authors' file, built as their `ReplayBuffer.add_trajectory` does;
/// tests change them before writing.
struct Fields {
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<bool>,
    mc_rewards: Vec<f32>,
    terminal_obs: Vec<f32>,
    terminal_discounts: Vec<f32>,
    /// Datasets not to write.
    skip: Vec<&'static str>,
}

impl Fields {
    /// `reverse`: the authors' order (last step first); false writes time order.
    fn new(trajs: &[Traj], reverse: bool) -> Self {
        let (obs_dim, act_dim) = (trajs[0].states[0].len(), trajs[0].actions[0].len());
        let mut f = Fields {
            obs_dim,
            act_dim,
            obs: vec![],
            actions: vec![],
            rewards: vec![],
            next_obs: vec![],
            terminals: vec![],
            mc_rewards: vec![],
            terminal_obs: vec![],
            terminal_discounts: vec![],
            skip: vec![],
        };
        for tr in trajs {
            let len = tr.rewards.len();
            let mut rows = Vec::new();
            let (mut mc, mut factor) = (0.0f64, 1.0f64);
            for t in (0..len).rev() {
                factor *= GAMMA;
                mc = tr.rewards[t] as f64 + GAMMA * mc;
                rows.push((t, mc as f32, factor as f32));
            }
            if !reverse {
                rows.reverse();
            }
            for (t, mc, disc) in rows {
                f.obs.extend(&tr.states[t]);
                f.actions.extend(&tr.actions[t]);
                f.rewards.push(tr.rewards[t]);
                f.next_obs.extend(&tr.states[t + 1]);
                f.terminals.push(tr.done && t + 1 == len);
                f.mc_rewards.push(mc);
                f.terminal_obs.extend(&tr.states[len]);
                f.terminal_discounts.push(disc);
            }
        }
        f
    }

    /// Moves the first `k` rows to the end, as a ring buffer that wrapped around by `k`
    /// rows would store them.
    fn rotate_rows(&mut self, k: usize) {
        let (o, a) = (self.obs_dim, self.act_dim);
        self.obs.rotate_left(k * o);
        self.actions.rotate_left(k * a);
        self.rewards.rotate_left(k);
        self.next_obs.rotate_left(k * o);
        self.terminals.rotate_left(k);
        self.mc_rewards.rotate_left(k);
        self.terminal_obs.rotate_left(k * o);
        self.terminal_discounts.rotate_left(k);
    }

    fn write(&self, path: &Path) {
        let file = h5::File::create(path).unwrap();
        let put = |name: &str, cols: usize, data: &[f32]| {
            if self.skip.contains(&name) {
                return;
            }
            let rows = data.len() / cols;
            file.new_dataset::<f32>()
                .lzf()
                .shape([rows, cols])
                .create(name)
                .unwrap()
                .write_raw(data)
                .unwrap();
        };
        put("obs", self.obs_dim, &self.obs);
        put("actions", self.act_dim, &self.actions);
        put("rewards", 1, &self.rewards);
        put("mc_rewards", 1, &self.mc_rewards);
        put("terminal_obs", self.obs_dim, &self.terminal_obs);
        put("terminal_discounts", 1, &self.terminal_discounts);
        put("next_obs", self.obs_dim, &self.next_obs);
        if !self.skip.contains(&"terminals") {
            file.new_dataset::<bool>()
                .lzf()
                .shape([self.terminals.len(), 1])
                .create("terminals")
                .unwrap()
                .write_raw(&self.terminals)
                .unwrap();
        }
        if !self.skip.contains(&"discount_factor") {
            file.new_dataset::<f64>()
                .create("discount_factor")
                .unwrap()
                .write_scalar(&GAMMA)
                .unwrap();
        }
    }
}

/// Walker-Params (obs 17, act 6): a terminated trajectory of 4 steps, then 3 and 5 steps
/// that end without termination.
fn walker_trajs() -> Vec<Traj> {
    let (o, a) = (
        EnvName::WalkerParams.obs_dim(),
        EnvName::WalkerParams.act_dim(),
    );
    vec![
        traj(0, 4, o, a, true),
        traj(1, 3, o, a, false),
        traj(2, 5, o, a, false),
    ]
}

fn write_walker(dir: &Path, edit: impl FnOnce(&mut Fields)) -> PathBuf {
    let mut f = Fields::new(&walker_trajs(), true);
    edit(&mut f);
    let path = dir.join("buffers_walker_param_train_3_sub_task_0.hdf5");
    f.write(&path);
    path
}

fn error_of(path: &Path, env: EnvName) -> String {
    read_authors_buffer(path, env, 3)
        .expect_err("the import should fail")
        .to_string()
}

#[test]
fn imports_reverse_order_trajectories_in_time_order() {
    let _serial = serial();
    let dir = tmp("good");
    let path = write_walker(&dir, |_| {});
    let trajs = walker_trajs();
    let (d, written) = {
        let (p, d) = import_hdf5(&path, EnvName::WalkerParams, 3, &dir.join("data")).unwrap();
        (d, p)
    };
    assert_eq!(written, dir.join("data/walker-params/task-3.safetensors"));
    assert_eq!(d.meta.env, "walker-params");
    assert_eq!((d.meta.task, d.meta.gamma), (3, GAMMA));
    assert_eq!(d.meta.algo, IMPORT_ALGO);
    assert_eq!(d.meta.task_params, None);
    assert_eq!((d.len(), d.trajectories()), (12, 3));
    assert_eq!(d.episode, [0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]);
    assert_eq!(d.train_step, (0..12).collect::<Vec<u64>>());
    let b = &d.buffer;
    let o = b.obs_dim;
    let mut row = 0;
    for tr in &trajs {
        let len = tr.rewards.len();
        // The definition, sum_{i >= t} gamma^(i-t) r_i, term by term.
        let expected_returns: Vec<f64> = (0..len)
            .map(|t| {
                (t..len)
                    .map(|i| GAMMA.powi((i - t) as i32) * tr.rewards[i] as f64)
                    .sum()
            })
            .collect();
        for (t, expected_return) in expected_returns.iter().enumerate() {
            let at = |v: &[f32]| v[row * o..(row + 1) * o].to_vec();
            assert_eq!(at(&b.obs), tr.states[t], "obs of row {row}");
            assert_eq!(at(&b.next_obs), tr.states[t + 1], "next_obs of row {row}");
            assert_eq!(
                at(&b.terminal_obs),
                tr.states[len],
                "terminal_obs of row {row}"
            );
            assert_eq!(&b.actions[row * 6..(row + 1) * 6], &tr.actions[t][..]);
            assert_eq!(b.rewards[row], tr.rewards[t]);
            let mc = b.mc_return[row] as f64;
            assert!(
                (mc - expected_return).abs() < 1e-5,
                "mc_return of row {row}: {mc}"
            );
            let disc = if tr.done {
                0.0
            } else {
                GAMMA.powi((len - t) as i32)
            };
            assert!(
                (b.terminal_discount[row] as f64 - disc).abs() < 1e-6,
                "terminal_discount of row {row}: {}",
                b.terminal_discount[row]
            );
            let term = if tr.done && t + 1 == len { 1.0 } else { 0.0 };
            assert_eq!(b.terminals[row], term, "terminals of row {row}");
            row += 1;
        }
    }
    // The written file reads back as the same data.
    assert_eq!(
        read_task_data_for(&written, EnvName::WalkerParams).unwrap(),
        d
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cli_writes_the_task_file_atomically_and_fails_cleanly() {
    let _serial = serial();
    let dir = tmp("cli");
    let path = write_walker(&dir, |_| {});
    let out_dir = dir.join("data");
    let run = |input: &Path, env: &str| {
        Command::new(env!("CARGO_BIN_EXE_native"))
            .args(["data", "import-hdf5", "--env", env, "--task", "3"])
            .arg(input)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap()
    };
    let out = run(&path, "walker-params");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("12 transitions in 3 trajectories (1 terminated)"),
        "{stdout}"
    );
    let file = out_dir.join("walker-params/task-3.safetensors");
    let data = read_task_data_for(&file, EnvName::WalkerParams).unwrap();
    assert_eq!(
        data,
        read_authors_buffer(&path, EnvName::WalkerParams, 3).unwrap()
    );
    // Only the task file is left (the temporary file was renamed).
    let names: Vec<_> = std::fs::read_dir(out_dir.join("walker-params"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["task-3.safetensors"]);
    // A second import of the task is refused without --force, and leaves the file alone.
    let before = std::fs::read(&file).unwrap();
    let out = run(&path, "walker-params");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("task-3.safetensors already exists: pass --force"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&file).unwrap(), before);
    // A bad import writes nothing and says why in one line.
    let out = run(&path, "cheetah-vel");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("'obs' has 17 columns"), "{stderr}");
    assert!(!out_dir.join("cheetah-vel").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn time_limit_flags_are_not_terminations() {
    let _serial = serial();
    // Cheetah-Vel: two full 200-step episodes, `terminals` set on each last step (the time
    // limit): both are bootstrapped, not terminated.
    let dir = tmp("timelimit");
    let (o, a) = (20, 6);
    let f = Fields::new(&[traj(0, 200, o, a, true), traj(1, 200, o, a, true)], true);
    let path = dir.join("vel.hdf5");
    f.write(&path);
    let d = read_authors_buffer(&path, EnvName::CheetahVel, 3).unwrap();
    assert_eq!((d.len(), d.trajectories()), (400, 2));
    assert!(d.buffer.terminals.iter().all(|&t| t == 0.0));
    assert!((d.buffer.terminal_discount[199] as f64 - GAMMA).abs() < 1e-7);
    assert!((d.buffer.terminal_discount[200] as f64 - GAMMA.powi(200)).abs() < 1e-6);
    // A shorter trajectory that ends with `terminals` set would be a termination, which
    // Cheetah-Vel does not have: the data is not Cheetah-Vel's.
    let f = Fields::new(&[traj(0, 5, o, a, true)], true);
    f.write(&path);
    let e = error_of(&path, EnvName::CheetahVel);
    assert!(e.contains("has no termination"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn wrong_shapes_are_rejected() {
    let _serial = serial();
    let dir = tmp("shapes");
    let path = write_walker(&dir, |_| {});
    let e = error_of(&path, EnvName::CheetahVel);
    assert!(
        e.contains("'obs' has 17 columns, but cheetah-vel observations have 20")
            && e.contains("walker-params"),
        "{e}"
    );
    let e = error_of(&path, EnvName::AntDir);
    assert!(
        e.contains("'obs' has 17 columns, but ant-dir observations have 27"),
        "{e}"
    );
    let path = write_walker(&dir, |f| {
        f.actions.truncate(11 * 6);
    });
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("'actions' has 11 rows, 'obs' has 12"), "{e}");
    let path = write_walker(&dir, |f| {
        f.mc_rewards.push(0.0);
    });
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("'mc_rewards' has 13 rows, 'obs' has 12"), "{e}");
    let e = read_authors_buffer(&path, EnvName::WalkerParams, 99)
        .unwrap_err()
        .to_string();
    assert!(e.contains("99"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nan_and_inf_are_rejected_with_field_and_row() {
    let _serial = serial();
    let dir = tmp("nonfinite");
    let path = write_walker(&dir, |f| f.rewards[2] = f32::NAN);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("'rewards' has NaN at row 2"), "{e}");
    let path = write_walker(&dir, |f| f.obs[17 + 3] = f32::INFINITY);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("'obs' has an infinite value"), "{e}");
    assert!(e.contains("at row 1, column 3"), "{e}");
    let path = write_walker(&dir, |f| f.terminal_discounts[5] = f32::NEG_INFINITY);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(
        e.contains("'terminal_discounts' has an infinite value"),
        "{e}"
    );
    assert!(e.contains("row 5"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn truncated_missing_and_misordered_files_are_rejected() {
    let _serial = serial();
    let dir = tmp("bad");
    let good = write_walker(&dir, |_| {});
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.join("cut.hdf5");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = error_of(&cut, EnvName::WalkerParams);
    assert!(
        e.contains("cut.hdf5") && e.contains("cannot read it as HDF5"),
        "{e}"
    );
    let e = error_of(&dir.join("absent.hdf5"), EnvName::WalkerParams);
    assert!(
        e.contains("absent.hdf5") && e.contains("No such file"),
        "{e}"
    );

    let path = write_walker(&dir, |f| f.skip.push("mc_rewards"));
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("dataset 'mc_rewards' is missing"), "{e}");
    let path = write_walker(&dir, |f| f.skip.push("discount_factor"));
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("dataset 'discount_factor' is missing"), "{e}");

    // Rows in time order (not the authors' reverse order) are refused at row 0.
    let f = Fields::new(&walker_trajs(), false);
    let path = dir.join("forward.hdf5");
    f.write(&path);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(
        e.contains("'terminal_discounts' is") && e.contains("at row 0"),
        "{e}"
    );
    // A ring buffer that wrapped around starts inside a trajectory: refused the same way.
    let mut f = Fields::new(&walker_trajs(), true);
    f.rotate_rows(2);
    f.write(&path);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("wrapped around"), "{e}");
    // A discount that neither continues the trajectory nor starts the next one.
    let path = write_walker(&dir, |f| f.terminal_discounts[2] = 0.5);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(
        e.contains("'terminal_discounts' is 0.5 at row 2: expected 0.970299 (gamma^3"),
        "{e}"
    );
    // Fields that contradict each other: a stored return that the rewards do not give.
    let path = write_walker(&dir, |f| f.mc_rewards[6] += 1.0);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(
        e.contains("'mc_rewards' is") && e.contains("at row 6"),
        "{e}"
    );
    // `next_obs` that does not chain to the row before (in reverse order).
    let path = write_walker(&dir, |f| f.next_obs[17 * 9] += 1.0);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(
        e.contains("'next_obs' at row 9 is not 'obs' at row 8"),
        "{e}"
    );
    // `terminals` set inside a trajectory.
    let path = write_walker(&dir, |f| f.terminals[1] = true);
    let e = error_of(&path, EnvName::WalkerParams);
    assert!(e.contains("'terminals' is set at row 1"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A dataset that declares 2^24 rows (chunked, nothing written: the file stays small) is
/// refused from its shape, before anything is read or allocated for it.
#[test]
fn a_huge_declared_dataset_is_refused_from_its_shape() {
    let _g = serial();
    let dir = tmp("huge");
    let path = dir.join("huge.hdf5");
    {
        let file = h5::File::create(&path).unwrap();
        file.new_dataset::<f32>()
            .chunk([1024, 17])
            .shape([1usize << 24, 17])
            .create("obs")
            .unwrap();
    }
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(size < 1 << 20, "the file itself is small ({size} bytes)");
    let err = error_of(&path, EnvName::WalkerParams);
    assert!(err.contains("'obs' has shape [16777216, 17]"), "{err}");
    assert!(err.contains("fewer than"), "{err}");
}

// ---------------------------------------------------------------------------------------
// Fuzzing: the importer on files whose datasets are damaged at random. The files are
// written by libhdf5, so the damage is to what they hold (values, row counts, missing
// datasets, order), which is what the importer's own checks read; libhdf5's parsing of
// damaged bytes is the C library's and is not fuzzed here.

#[path = "../../core/tests/fuzz_support/mod.rs"]
mod fuzz_support;
use fuzz_support::{bad_value, config, pos, read, Pos};
use native::data::format::{parse_task_data, task_data_bytes};
use proptest::prelude::*;

/// The float datasets of an authors' file, by index.
const FLOAT_SETS: [&str; 7] = [
    "obs",
    "actions",
    "rewards",
    "next_obs",
    "mc_rewards",
    "terminal_obs",
    "terminal_discounts",
];

impl Fields {
    /// Float dataset `i` of [`FLOAT_SETS`] and its row width.
    fn floats(&mut self, i: usize) -> (&mut Vec<f32>, usize) {
        let (o, a) = (self.obs_dim, self.act_dim);
        match i % FLOAT_SETS.len() {
            0 => (&mut self.obs, o),
            1 => (&mut self.actions, a),
            2 => (&mut self.rewards, 1),
            3 => (&mut self.next_obs, o),
            4 => (&mut self.mc_rewards, 1),
            5 => (&mut self.terminal_obs, o),
            _ => (&mut self.terminal_discounts, 1),
        }
    }
}

/// One change to the datasets of a valid file.
#[derive(Clone, Debug)]
enum DatasetEdit {
    /// One value of a float dataset set to a bad one (NaN, infinite, huge, negative, ...).
    Value(usize, Pos, f32),
    /// One value of a float dataset moved a little.
    Nudge(usize, Pos, f32),
    /// The last rows of one float dataset dropped.
    Shorten(usize, usize),
    /// A dataset left out (`terminals` and `discount_factor` included).
    Skip(usize),
    /// One terminal flag flipped.
    Terminal(Pos),
    /// All rows rotated, as a ring buffer that wrapped around stores them.
    Rotate(Pos),
}

fn dataset_edit() -> impl Strategy<Value = DatasetEdit> {
    prop_oneof![
        (0..7usize, pos(), bad_value()).prop_map(|(i, p, v)| DatasetEdit::Value(i, p, v)),
        (0..7usize, pos(), -1.0f32..1.0).prop_map(|(i, p, d)| DatasetEdit::Nudge(i, p, d)),
        (0..7usize, 1..6usize).prop_map(|(i, k)| DatasetEdit::Shorten(i, k)),
        (0..9usize).prop_map(DatasetEdit::Skip),
        pos().prop_map(DatasetEdit::Terminal),
        pos().prop_map(DatasetEdit::Rotate),
    ]
}

fn apply_dataset_edit(f: &mut Fields, e: &DatasetEdit) {
    match *e {
        DatasetEdit::Value(i, p, v) | DatasetEdit::Nudge(i, p, v) => {
            let nudge = matches!(e, DatasetEdit::Nudge(..));
            let (data, _) = f.floats(i);
            if !data.is_empty() {
                let k = p.of(data.len());
                data[k] = if nudge { data[k] + v } else { v };
            }
        }
        DatasetEdit::Shorten(i, k) => {
            let (data, cols) = f.floats(i);
            let keep = data.len().saturating_sub(k * cols);
            data.truncate(keep);
        }
        DatasetEdit::Skip(i) => {
            let names = [&FLOAT_SETS[..], &["terminals", "discount_factor"]].concat();
            f.skip.push(names[i % names.len()]);
        }
        DatasetEdit::Terminal(p) => {
            let k = p.of(f.terminals.len());
            f.terminals[k] = !f.terminals[k];
        }
        DatasetEdit::Rotate(p) => {
            // Over the rows every dataset still has (an earlier edit may have shortened one).
            let flags = f.terminals.len();
            let rows = (0..FLOAT_SETS.len())
                .map(|i| {
                    let (data, cols) = f.floats(i);
                    data.len() / cols
                })
                .chain([flags])
                .min()
                .unwrap_or(0);
            f.rotate_rows(p.of(rows));
        }
    }
}

/// Imports an edited file: an error, or data that the native reader takes back unchanged.
fn import_edited(edits: &[DatasetEdit]) -> Result<(), TestCaseError> {
    let _g = serial();
    let path = write_walker(&tmp("fuzz"), |f| {
        edits.iter().for_each(|e| apply_dataset_edit(f, e))
    });
    let imported = read("read_authors_buffer", || {
        read_authors_buffer(&path, EnvName::WalkerParams, 3)
    })?;
    if let Ok(data) = imported {
        let bytes = task_data_bytes(&data).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let back = parse_task_data(&path, &bytes).map_err(|e| {
            TestCaseError::fail(format!("an imported file does not read back: {e}"))
        })?;
        prop_assert_eq!(back.buffer.len(), data.buffer.len());
        prop_assert_eq!(back.episode, data.episode);
    }
    Ok(())
}

#[test]
fn an_unedited_file_imports() {
    import_edited(&[]).unwrap();
    let _g = serial();
    let dir = tmp("fuzz-valid");
    let data = read_authors_buffer(&write_walker(&dir, |_| {}), EnvName::WalkerParams, 3).unwrap();
    assert_eq!(data.buffer.len(), 12);
}

proptest! {
    #![proptest_config(config("hdf5_import", 256))]

    #[test]
    fn hdf5_import_edited(edits in prop::collection::vec(dataset_edit(), 1..4)) {
        import_edited(&edits)?;
    }

    /// Bytes that are not an HDF5 file at all.
    #[test]
    fn hdf5_import_arbitrary_bytes(bytes in fuzz_support::arbitrary_bytes()) {
        let _g = serial();
        let path = tmp("fuzz-bytes").join("bytes.hdf5");
        std::fs::write(&path, &bytes).unwrap();
        let r = read("read_authors_buffer", || read_authors_buffer(&path, EnvName::WalkerParams, 3))?;
        prop_assert!(r.is_err(), "arbitrary bytes imported");
    }
}
