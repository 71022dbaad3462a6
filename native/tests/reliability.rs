//! Files of long runs survive kills: the native binary is killed (SIGKILL) at known points of
//! `meta-train` and `collect` (between the logs and the checkpoint, right after a
//! checkpoint), resumed, and its model, data and logs compared with an uninterrupted run's.
//! Also: a second writer of a run folder is refused, stale temporary files are removed, a
//! run whose parameters go non-finite stops and keeps its last good checkpoint, and a
//! checkpoint that is corrupt, at an impossible step or of another configuration is refused
//! with a message naming it.
//!
//! The kill points are made deterministic by the test-only variables
//! `MACAW_TEST_PAUSE_BEFORE_CHECKPOINT` / `MACAW_TEST_PAUSE_AFTER_CHECKPOINT` (milliseconds
//! to sleep there, announced on stderr) and `MACAW_TEST_NAN_AFTER_STEP` (the parameters are
//! replaced by NaN after that meta-step).

mod support;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use macaw_core::tensor_file::TensorFile;
use macaw_core::{checkpoint, model_file, Cpu};
use native::data::format::{read_task_data, task_path};
use native::envs::EnvName;
use native::train::learner::Learner;
use native::train::{self, StepRow};
use support::tiny_run::{make_data, tiny_config, tmp};

const BEFORE: &str = "MACAW_TEST_PAUSE_BEFORE_CHECKPOINT";
const AFTER: &str = "MACAW_TEST_PAUSE_AFTER_CHECKPOINT";
const NAN: &str = "MACAW_TEST_NAN_AFTER_STEP";
/// Long enough that the process is surely still paused when it is killed.
const PAUSE_MS: &str = "600000";

fn native(args: &[String], envs: &[(&str, &str)]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_native"));
    cmd.args(args);
    for v in [BEFORE, AFTER, NAN] {
        cmd.env_remove(v);
    }
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn run_ok(args: &[String], envs: &[(&str, &str)]) -> Output {
    let o = native(args, envs).output().unwrap();
    assert!(o.status.success(), "{args:?}: {}", text(&o));
    o
}

/// Starts the binary and returns once it has written `marker` to stderr `count` times (it
/// is then paused there), with the stderr seen so far.
fn start_until(args: &[String], envs: &[(&str, &str)], marker: &str) -> (Child, String) {
    let mut child = native(args, envs)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = String::new();
    loop {
        // A guard against a hang, not a timing check: the marker comes within seconds.
        match rx.recv_timeout(Duration::from_secs(300)) {
            Ok(line) => {
                seen += &line;
                seen.push('\n');
                if line.contains(marker) {
                    return (child, seen);
                }
            }
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{args:?} never printed `{marker}`; stderr:\n{seen}");
            }
        }
    }
}

/// SIGKILL, as the kernel's OOM killer or a power cut would end it (no cleanup runs).
fn kill(mut child: Child) {
    child.kill().unwrap();
    child.wait().unwrap();
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// The rows of a run's steps.csv without the wall-clock column, and that column.
fn step_rows(run: &Path) -> (Vec<StepRow>, Vec<f64>) {
    let rows: Vec<StepRow> = train::read_rows(&run.join("steps.csv")).unwrap();
    let seconds = rows.iter().map(|r| r.seconds).collect();
    let rows = rows
        .into_iter()
        .map(|r| StepRow { seconds: 0.0, ..r })
        .collect();
    (rows, seconds)
}

fn checkpoint_step(run: &Path) -> u64 {
    let bytes = std::fs::read(run.join("checkpoint.safetensors")).unwrap();
    let l = Learner::<Cpu>::from_checkpoint(&bytes).unwrap();
    assert!(l.is_finite());
    l.steps()
}

/// Model files compared by content (their metadata's order in the file may differ).
fn same_tensor_files(a: &Path, b: &Path) {
    let read = |p: &Path| TensorFile::from_bytes(&std::fs::read(p).unwrap()).unwrap();
    assert_eq!(read(a), read(b), "{} == {}", a.display(), b.display());
}

fn meta_train_args(cfg: &Path, run: &Path, export: &Path, resume: bool) -> Vec<String> {
    let mut a = vec![
        "meta-train".to_string(),
        "--config".into(),
        s(cfg),
        "--run".into(),
        s(run),
        "--out".into(),
        s(export),
        "--no-collect".into(),
    ];
    if resume {
        a.push("--resume".into());
    }
    a
}

#[test]
fn meta_train_killed_at_every_kind_of_point_resumes_to_the_uninterrupted_run() {
    let root = tmp("rel-meta");
    let data = root.join("data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let cfg = root.join("config.json");
    std::fs::write(
        &cfg,
        serde_json::to_string_pretty(&tiny_config(data.clone(), 6)).unwrap(),
    )
    .unwrap();

    // The uninterrupted run.
    let (whole, whole_export) = (root.join("whole"), root.join("whole-export"));
    run_ok(&meta_train_args(&cfg, &whole, &whole_export, false), &[]);
    assert!(!whole.join("lock").exists(), "the lock goes with the run");

    let (run, export) = (root.join("killed"), root.join("killed-export"));
    let args = meta_train_args(&cfg, &run, &export, false);
    let resume = meta_train_args(&cfg, &run, &export, true);

    // 1. Killed after writing the logs of step 2 but before its checkpoint.
    let (p, _) = start_until(&args, &[(BEFORE, PAUSE_MS)], BEFORE);
    kill(p);
    assert!(!run.join("checkpoint.safetensors").exists());
    assert_eq!(
        step_rows(&run).0.last().unwrap().step,
        2,
        "logs reach step 2"
    );
    assert!(run.join("lock").exists(), "a killed run leaves its lock");
    // A temporary file of a killed writer (a pid that no longer runs).
    let dead = {
        let mut c = Command::new("true").spawn().unwrap();
        let pid = c.id();
        c.wait().unwrap();
        pid
    };
    let stale = run.join(format!("checkpoint.safetensors.tmp-{dead}"));
    std::fs::write(&stale, b"half a checkpoint").unwrap();

    // 2. Resumed (from nothing: no checkpoint yet) and killed right after the checkpoint of
    // step 2; meanwhile a second writer of the folder is refused.
    let (p, _) = start_until(&resume, &[(AFTER, PAUSE_MS)], AFTER);
    assert!(!stale.exists(), "the stale temporary file was removed");
    assert_eq!(checkpoint_step(&run), 2);
    let second = native(&resume, &[]).output().unwrap();
    let msg = text(&second);
    assert_eq!(second.status.code(), Some(1), "{msg}");
    assert!(
        msg.contains(&format!("in use by process {}", p.id())) && msg.contains("lock"),
        "{msg}"
    );
    kill(p);

    // 3. Resumed; its parameters go non-finite at step 4: it stops with a message and the
    // checkpoint of step 2 stays.
    let o = native(&resume, &[(NAN, "4")]).output().unwrap();
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(1), "{msg}");
    assert!(
        msg.contains("non-finite") && msg.contains("step 2") && msg.contains("kept"),
        "{msg}"
    );
    assert_eq!(
        checkpoint_step(&run),
        2,
        "the last good checkpoint is intact"
    );

    // 4. Resumed and killed between the logs of step 4 and its checkpoint.
    let (p, _) = start_until(&resume, &[(BEFORE, PAUSE_MS)], BEFORE);
    kill(p);
    assert_eq!(checkpoint_step(&run), 2);
    assert_eq!(step_rows(&run).0.last().unwrap().step, 4);

    // 5. Resumed to the end.
    run_ok(&resume, &[]);
    assert_eq!(checkpoint_step(&run), 6);
    let (rows, seconds) = step_rows(&run);
    assert_eq!(
        rows,
        step_rows(&whole).0,
        "steps.csv row for row (but seconds)"
    );
    assert_eq!(
        rows.iter().map(|r| r.step).collect::<Vec<_>>(),
        (1..=6).collect::<Vec<_>>()
    );
    assert!(
        seconds.windows(2).all(|w| w[0] <= w[1]),
        "seconds add up over the processes: {seconds:?}"
    );
    assert_eq!(
        std::fs::read_to_string(run.join("eval.csv")).unwrap(),
        std::fs::read_to_string(whole.join("eval.csv")).unwrap(),
        "eval.csv"
    );
    same_tensor_files(
        &export.join("model.safetensors"),
        &whole_export.join("model.safetensors"),
    );
    same_tensor_files(
        &export.join("batches/task-2.safetensors"),
        &whole_export.join("batches/task-2.safetensors"),
    );
    let model = model_file::from_bytes::<Cpu>(
        &std::fs::read(export.join("model.safetensors")).unwrap(),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(model.info.train_steps, 6);
    assert!(!run.join("lock").exists());
    let leftovers: Vec<_> = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // A bit flipped in the finished run's checkpoint: resuming names the file and the cause.
    let ckpt = whole.join("checkpoint.safetensors");
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let last = bytes.len() - 3;
    bytes[last] ^= 0x01;
    std::fs::write(&ckpt, &bytes).unwrap();
    let o = native(&meta_train_args(&cfg, &whole, &root.join("x"), true), &[])
        .output()
        .unwrap();
    let msg = text(&o);
    assert_eq!(o.status.code(), Some(1), "{msg}");
    assert!(
        msg.contains("checksum mismatch") && msg.contains(&s(&ckpt)),
        "{msg}"
    );
    std::fs::remove_dir_all(&root).ok();
}

/// A checkpoint rewritten with `edit` (its model metadata and optimiser header as JSON) and
/// sealed again, as a writer with a bug (not a flipped bit) would leave it.
fn rewrite_checkpoint(path: &Path, edit: impl Fn(&mut serde_json::Value, &mut serde_json::Value)) {
    let mut f = TensorFile::from_bytes(&std::fs::read(path).unwrap()).unwrap();
    let mut model: serde_json::Value =
        serde_json::from_str(&f.metadata[model_file::METADATA_KEY]).unwrap();
    let mut header: serde_json::Value =
        serde_json::from_str(&f.metadata["macaw_checkpoint"]).unwrap();
    edit(&mut model, &mut header);
    f.metadata
        .insert(model_file::METADATA_KEY.into(), model.to_string());
    f.metadata
        .insert("macaw_checkpoint".into(), header.to_string());
    checkpoint::seal(&mut f);
    std::fs::write(path, f.to_bytes()).unwrap();
}

#[test]
fn checkpoints_that_do_not_belong_to_the_run_are_refused() {
    let root = tmp("rel-belong");
    let data = root.join("data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = native::mujoco::default_models_dir();
    let config = tiny_config(data.clone(), 2);
    let good = root.join("good");
    train::run(&config, &good, &models, false, true).unwrap();
    let copy = |name: &str| -> PathBuf {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in [
            "config.json",
            "checkpoint.safetensors",
            "steps.csv",
            "eval.csv",
        ] {
            std::fs::copy(good.join(f), d.join(f)).unwrap();
        }
        d
    };
    let resume_err = |d: &Path| {
        format!(
            "{:#}",
            train::run(&config, d, &models, true, true).unwrap_err()
        )
    };

    // A step header of 1,000,000 in a 2-step run (model and header agree, checksum valid).
    let d = copy("far");
    rewrite_checkpoint(&d.join("checkpoint.safetensors"), |m, h| {
        m["train_steps"] = 1_000_000.into();
        h["step"] = 1_000_000.into();
    });
    let e = resume_err(&d);
    assert!(e.contains("step 1000000") && e.contains("2 steps"), "{e}");
    assert!(e.contains("checkpoint.safetensors"), "{e}");

    // The header and the model disagree.
    let d = copy("disagree");
    rewrite_checkpoint(&d.join("checkpoint.safetensors"), |_, h| {
        h["step"] = 1_000_000.into();
    });
    let e = resume_err(&d);
    assert!(e.contains("train_steps 2"), "{e}");

    // Another policy learning rate than config.json's.
    let d = copy("lr");
    rewrite_checkpoint(&d.join("checkpoint.safetensors"), |m, _| {
        m["config"]["outer"]["policy_lr"] = 0.5.into();
    });
    let e = resume_err(&d);
    assert!(
        e.contains("macaw.outer.policy_lr is 0.5 in the checkpoint"),
        "{e}"
    );

    // Without a checksum (an old checkpoint): refused, saying why.
    let d = copy("old");
    let p = d.join("checkpoint.safetensors");
    let mut f = TensorFile::from_bytes(&std::fs::read(&p).unwrap()).unwrap();
    f.metadata.remove(checkpoint::CHECKSUM_KEY);
    std::fs::write(&p, f.to_bytes()).unwrap();
    let e = resume_err(&d);
    assert!(e.contains("without a checksum"), "{e}");

    // The untouched copy resumes (nothing left to do) to the same model.
    let d = copy("same");
    let out = train::run(&config, &d, &models, true, true).unwrap();
    assert_eq!(out.model.info.train_steps, 2);
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn a_flipped_bit_in_a_data_file_is_an_error_naming_it() {
    let root = tmp("rel-data");
    make_data(&root, EnvName::CheetahVel, &[0]);
    let path = task_path(&root, EnvName::CheetahVel, 0);
    let good = std::fs::read(&path).unwrap();
    read_task_data(&path).unwrap();
    let mut bytes = good.clone();
    let at = bytes.len() - 5;
    bytes[at] ^= 0x02;
    std::fs::write(&path, &bytes).unwrap();
    let e = read_task_data(&path).unwrap_err().to_string();
    assert!(
        e.contains("checksum mismatch") && e.contains(&s(&path)),
        "{e}"
    );
    // A file written before checksums existed (none in its metadata) still reads.
    let mut f = TensorFile::from_bytes(&good).unwrap();
    assert!(f.metadata.remove(checkpoint::CHECKSUM_KEY).is_some());
    std::fs::write(&path, f.to_bytes()).unwrap();
    read_task_data(&path).unwrap();
    std::fs::remove_dir_all(&root).ok();
}

fn collect_args(out: &Path, resume: bool) -> Vec<String> {
    let mut a: Vec<String> = [
        "collect",
        "--env",
        "cheetah-vel",
        "--tasks",
        "1",
        "--mode",
        "per-task",
        "--steps",
        "1200",
        "--random-steps",
        "400",
        "--checkpoint-every",
        "2",
        "--eval-every",
        "400",
        "--seed",
        "5",
        "--out",
    ]
    .iter()
    .map(|x| x.to_string())
    .collect();
    a.push(s(out));
    if resume {
        a.push("--resume".into());
    }
    a
}

/// The parts of `collect-<run>.json` that do not depend on wall-clock time or on which
/// process collected what (`stats` is the speed of the last process).
fn collect_report(out: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join("cheetah-vel").join("collect-task-1.json")).unwrap(),
    )
    .unwrap();
    v.as_object_mut().unwrap().remove("stats");
    v
}

#[test]
fn collect_killed_after_checkpoints_resumes_to_the_uninterrupted_data() {
    let root = tmp("rel-collect");
    let whole = root.join("whole");
    run_ok(&collect_args(&whole, false), &[]);

    let out = root.join("killed");
    let ckpt = out.join("cheetah-vel/checkpoints/task-1.ckpt");
    // Killed right after the checkpoint of episode 2, then after that of episode 4.
    let (p, _) = start_until(&collect_args(&out, false), &[(AFTER, PAUSE_MS)], AFTER);
    assert!(ckpt.is_file());
    // A second collection of the same task into the same folder is refused meanwhile.
    let second = native(&collect_args(&out, true), &[]).output().unwrap();
    let msg = text(&second);
    assert_ne!(second.status.code(), Some(0), "{msg}");
    assert!(
        msg.contains(&format!("in use by process {}", p.id())),
        "{msg}"
    );
    kill(p);
    let (p, _) = start_until(&collect_args(&out, true), &[(AFTER, PAUSE_MS)], AFTER);
    kill(p);
    // A flipped bit in the checkpoint is an error naming it; the intact one resumes.
    let good = std::fs::read(&ckpt).unwrap();
    let mut bad = good.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x04;
    std::fs::write(&ckpt, &bad).unwrap();
    let o = native(&collect_args(&out, true), &[]).output().unwrap();
    let msg = text(&o);
    assert_ne!(o.status.code(), Some(0), "{msg}");
    assert!(
        msg.contains("checksum mismatch") && msg.contains("task-1.ckpt"),
        "{msg}"
    );
    std::fs::write(&ckpt, &good).unwrap();
    run_ok(&collect_args(&out, true), &[]);

    assert!(!ckpt.exists(), "the checkpoint goes when the run is done");
    let file = |d: &Path| read_task_data(&task_path(d, EnvName::CheetahVel, 1)).unwrap();
    let (a, b) = (file(&whole), file(&out));
    assert_eq!(a.len(), 1200);
    assert_eq!(a, b, "the resumed data equals the uninterrupted run's");
    assert!(
        b.train_step.last().copied().unwrap_or(0) > 0,
        "the agent trained"
    );
    let report = collect_report(&out);
    assert_eq!(report["evals"].as_array().unwrap().len(), 3, "{report}");
    assert_eq!(report, collect_report(&whole), "the same evaluations");
    std::fs::remove_dir_all(&root).ok();
}
