//! The command line never replaces what a user made without being asked, refuses sizes
//! beyond its limits with a clear error (exit status 1, no panic, no abort, no hang), and
//! merges `--config` files with the flags given beside them.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use clap::Parser;
use macaw_core::tensor_file::TensorFile;
use native::cli::meta_train::MetaTrainArgs;
use native::data::format::task_path;
use native::envs::EnvName;
use native::train::TrainConfig;
use support::tiny_run::{make_data, tiny_config, tmp};

/// The committed Cheetah-Vel model, by an absolute path (the tests run the binary in other
/// folders).
const COMMITTED_MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../models/cheetah-vel/model.safetensors"
);

fn native_in(dir: Option<&Path>, args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_native"));
    cmd.args(args);
    if let Some(d) = dir {
        cmd.current_dir(d);
    }
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd.output().expect("could not run the native binary")
}

fn native(args: &[&str]) -> Output {
    native_in(None, args, &[])
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Exit status 1 with `msg` in the output, and no panic.
fn fails_with(o: &Output, msg: &str) {
    let t = text(o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains(msg), "expected `{msg}` in: {t}");
    assert!(!t.contains("panicked"), "{t}");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn collect_never_replaces_a_task_file_unless_forced() {
    let data = tmp("safety-collect");
    make_data(&data, EnvName::CheetahVel, &[0]);
    let file = task_path(&data, EnvName::CheetahVel, 0);
    let before = std::fs::read(&file).unwrap();
    let base = [
        "collect",
        "--env",
        "cheetah-vel",
        "--tasks",
        "0",
        "--out",
        s(&data),
    ];
    let with = |extra: &[&str]| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend_from_slice(extra);
        native(&a)
    };

    // Zero and absurd counts are refused before anything runs.
    fails_with(&with(&["--steps", "0"]), "--steps must be at least 1");
    fails_with(&with(&["--steps", "9223372036854775808"]), "2^24");
    fails_with(&with(&["--steps", "10", "--jobs", "0"]), "--jobs");
    fails_with(&with(&["--steps", "10", "--lr", "0"]), "--lr");
    // An existing file is an error that names it and the flag.
    let o = with(&["--steps", "10"]);
    fails_with(&o, "--force");
    assert!(text(&o).contains(s(&file)), "{}", text(&o));
    // --resume keeps it (nothing else to collect here).
    let o = with(&["--steps", "10", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(&file).unwrap(),
        before,
        "the file is untouched"
    );

    // --resume with one more task collects only that one.
    let o = native(&[
        "collect",
        "--env",
        "cheetah-vel",
        "--tasks",
        "0,1",
        "--steps",
        "10",
        "--out",
        s(&data),
        "--resume",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(std::fs::read(&file).unwrap(), before, "task 0 is kept");
    let t1 = native::data::read_task_data(&task_path(&data, EnvName::CheetahVel, 1)).unwrap();
    assert_eq!(t1.meta.task, 1);

    // --force replaces it.
    let o = with(&["--steps", "10", "--force"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_ne!(std::fs::read(&file).unwrap(), before, "replaced on request");
}

#[test]
fn sizes_beyond_the_limits_are_clear_errors() {
    let dir = tmp("safety-limits");
    let out = dir.join("r.json");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "rollout",
                "--env",
                "cheetah-vel",
                "--task",
                "0",
                "--out",
                s(&out),
                "--steps",
                "18446744073709551615",
            ],
            "above the limit",
        ),
        (
            vec!["eval", "--batch-size", "10000000000"],
            "--batch-size is 10000000000, above the limit",
        ),
        (
            vec!["eval", "--rollouts", "0"],
            "--rollouts must be at least 1",
        ),
        (
            vec![
                "eval",
                "--model",
                COMMITTED_MODEL,
                "--tasks",
                "2,7",
                "--adapt-on-tasks",
                "3",
            ],
            "--adapt-on-tasks names 1 tasks for the 2 tasks evaluated (2,7)",
        ),
        (
            vec![
                "eval",
                "--model",
                COMMITTED_MODEL,
                "--tasks",
                "2",
                "--adapt-on-tasks",
                "99",
            ],
            "99",
        ),
        (
            vec![
                "collect",
                "--env",
                "cheetah-vel",
                "--steps",
                "9223372036854775808",
            ],
            "is not below 16777216",
        ),
        (
            vec!["bench-agents", "--updates", "0"],
            "--updates must be in 1..=100000",
        ),
        (vec!["bench-envs", "--seconds", "inf"], "--seconds"),
        (vec!["bench-envs", "--seconds", "0"], "--seconds"),
        (vec!["bench-envs", "--repeat", "0"], "--repeat"),
        (vec!["fewshot", "--ways", "100000000"], "--ways"),
        (
            vec!["finetune", "--eval-rollouts", "0"],
            "--eval-rollouts must be at least 1",
        ),
        (
            vec!["finetune", "--policy-lr", "nan"],
            "--policy-lr must be",
        ),
        (vec!["finetune", "--value-lr", "2"], "--value-lr must be"),
        (
            vec!["finetune", "--warmup-trajectories", "0"],
            "--warmup-trajectories",
        ),
        (
            vec!["finetune", "--policy-steps", "10"],
            "--policy-steps counts the authors'",
        ),
        (
            vec!["finetune", "--algo", "pearl", "--offline-in-pool", "true"],
            "PEARL+FT takes none of them",
        ),
        (
            vec!["meta-train", "--steps", "0"],
            "steps must be at least 1",
        ),
        (
            vec!["pearl-train", "--steps", "0"],
            "steps must be at least 1",
        ),
    ];
    for (args, msg) in cases {
        let o = native_in(Some(&dir), &args, &[]);
        fails_with(&o, msg);
    }
    // meta-train --steps 0 did not start collecting data.
    assert!(!dir.join("data").exists());
}

#[test]
fn replay_of_non_finite_states_fails() {
    let dir = tmp("safety-replay");
    let file = dir.join("r.json");
    let o = native(&[
        "rollout",
        "--env",
        "cheetah-vel",
        "--task",
        "0",
        "--steps",
        "5",
        "--out",
        s(&file),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    v["qpos"][0][1] = serde_json::json!(1e308);
    std::fs::write(&file, v.to_string()).unwrap();
    let o = native(&["replay", "--file", s(&file)]);
    fails_with(&o, "non-finite");
}

fn batch_file(tasks: usize, n: usize, obs: usize, act: usize) -> Vec<u8> {
    let mut f = TensorFile::default();
    for prefix in ["inner", "outer"] {
        for (field, w) in [
            ("obs", obs),
            ("actions", act),
            ("mc_return", 0),
            ("terminal_obs", obs),
            ("terminal_discount", 0),
        ] {
            let shape = if w == 0 {
                vec![tasks, n]
            } else {
                vec![tasks, n, w]
            };
            let len = shape.iter().product();
            f.insert(format!("{prefix}.{field}"), shape, vec![0.5; len]);
        }
    }
    f.to_bytes()
}

#[test]
fn conformance_refuses_empty_batch_files() {
    let dir = tmp("safety-conformance");
    let model = Path::new(COMMITTED_MODEL);
    for (name, tasks, n) in [("no-tasks", 0, 4), ("no-transitions", 2, 0)] {
        let batch = dir.join(format!("{name}.safetensors"));
        std::fs::write(&batch, batch_file(tasks, n, 20, 6)).unwrap();
        let o = native(&[
            "conformance",
            "--model",
            s(model),
            "--batch",
            s(&batch),
            "--out",
            s(&dir.join("out.safetensors")),
        ]);
        fails_with(&o, "not a usable batch file");
    }
    assert!(!dir.join("out.safetensors").exists());
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                (c >> 1) ^ 0xedb8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

#[test]
fn a_png_that_declares_a_huge_image_is_refused_from_its_header() {
    let dir = tmp("safety-png");
    let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]); // 8-bit grayscale
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut png, b"IEND", &[]);
    assert!(png.len() < 100);
    for part in ["images_background", "images_evaluation"] {
        let d = dir.join(part).join("alpha").join("character01");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("0101_01.png"), &png).unwrap();
    }
    let o = native(&["fewshot", "--data", s(&dir), "--out", s(&dir.join("out"))]);
    fails_with(&o, "0101_01.png");
}

#[derive(Parser)]
struct Wrap {
    #[command(flatten)]
    args: MetaTrainArgs,
}

fn parse(args: &[&str]) -> MetaTrainArgs {
    let mut v = vec!["meta-train"];
    v.extend_from_slice(args);
    Wrap::try_parse_from(v).unwrap().args
}

/// A tiny Cheetah-Dir configuration (two tasks) whose data folder does not exist.
fn dir_config(data: PathBuf) -> TrainConfig {
    let mut c = tiny_config(data, 2);
    c.env = "cheetah-dir".into();
    c.train_tasks = vec![0, 1];
    c.test_tasks = vec![0];
    c
}

#[test]
fn config_files_and_flags_merge() {
    let dir = tmp("safety-config");
    let data = dir.join("data");
    make_data(&data, EnvName::CheetahDir, &[0, 1]);
    let file = dir.join("config.json");
    std::fs::write(
        &file,
        serde_json::to_string(&dir_config(dir.join("nowhere"))).unwrap(),
    )
    .unwrap();
    let f = s(&file);

    // The file's env is used, and its data folder, seed, variant and steps without flags.
    let c = native::cli::meta_train::resolve(&parse(&["--config", f])).unwrap();
    assert_eq!(c.env, "cheetah-dir");
    assert_eq!((c.seed, c.steps), (3, 2));
    assert_eq!(c.data_dir, dir.join("nowhere"));
    // Flags given on the command line override it.
    let c = native::cli::meta_train::resolve(&parse(&[
        "--config",
        f,
        "--seed",
        "5",
        "--data",
        s(&data),
        "--variant",
        "no-adv-head",
        "--preset",
        "smoke",
        "--eval-every",
        "1",
    ]))
    .unwrap();
    assert_eq!(c.env, "cheetah-dir");
    assert_eq!(c.seed, 5);
    assert_eq!(c.data_dir, data);
    assert_eq!(c.variant, native::train::Variant::NoAdvHead);
    assert!(!c.macaw.net.advantage_head);
    assert_eq!((c.steps, c.eval_every), (4, 1));
    // The missing-data check looks at the file's family in the flag's folder.
    assert!(native::train::missing_tasks(&c).unwrap().is_empty());
    let nowhere = native::cli::meta_train::resolve(&parse(&["--config", f])).unwrap();
    assert_eq!(native::train::missing_tasks(&nowhere).unwrap(), vec![0, 1]);
    // A whole family is missing in `collect`'s order (0, 1, ...), not training tasks first,
    // so the main job's automatic collection is `collect --env cheetah-vel`'s.
    let empty = dir.join("no-data");
    let whole = native::cli::meta_train::resolve(&parse(&["--data", s(&empty)])).unwrap();
    assert_eq!(
        native::train::missing_tasks(&whole).unwrap(),
        (0..40).collect::<Vec<usize>>()
    );
    // Another --env than the file's is an error; so is an unknown key.
    let err =
        native::cli::meta_train::resolve(&parse(&["--config", f, "--env", "ant-dir"])).unwrap_err();
    assert!(err.to_string().contains("disagrees"), "{err}");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    v["stepz"] = serde_json::json!(3);
    let typo = dir.join("typo.json");
    std::fs::write(&typo, v.to_string()).unwrap();
    let err = native::cli::meta_train::resolve(&parse(&["--config", s(&typo)])).unwrap_err();
    assert!(format!("{err:#}").contains("stepz"), "{err:#}");
    let o = native(&["meta-train", "--config", s(&typo), "--no-collect"]);
    fails_with(&o, "unknown field `stepz`");
}

#[test]
fn every_out_flag_refuses_to_replace_what_is_there() {
    let dir = tmp("safety-out");
    // A rollout file: refused, then replaced with --force.
    let file = dir.join("r.json");
    std::fs::write(&file, "mine").unwrap();
    let rollout = |extra: &[&str]| {
        let mut a = vec![
            "rollout",
            "--env",
            "cheetah-vel",
            "--task",
            "0",
            "--steps",
            "3",
        ];
        a.extend_from_slice(&["--out", s(&file)]);
        a.extend_from_slice(extra);
        native(&a)
    };
    fails_with(&rollout(&[]), "r.json already exists: pass --force");
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
    assert!(rollout(&["--force"]).status.success());
    assert!(native::record::Rollout::load(&file).is_ok());
    // conformance's output file is refused before its inputs are read.
    let o = native(&[
        "conformance",
        "--model",
        "missing.safetensors",
        "--batch",
        "missing.safetensors",
        "--out",
        s(&file),
    ]);
    fails_with(&o, "r.json already exists");
    // The generated glyph folders, and fewshot's CSV and chart.
    let glyphs = dir.join("glyphs");
    std::fs::create_dir_all(glyphs.join("images_background")).unwrap();
    let o = native(&["fewshot-generate", "--out", s(&glyphs), "--characters", "2"]);
    fails_with(&o, "images_background already exists");
    let runs = dir.join("fewshot");
    std::fs::create_dir_all(&runs).unwrap();
    std::fs::write(runs.join("fewshot.png"), "mine").unwrap();
    let o = native(&["fewshot", "--out", s(&runs), "--steps", "1"]);
    fails_with(&o, "fewshot.png already exists");
    // The output flags' former names still parse as aliases.
    assert_eq!(parse(&["--export", "e"]).out, Some(PathBuf::from("e")));
    assert_eq!(parse(&["--out", "e"]).out, Some(PathBuf::from("e")));
}

#[test]
fn a_data_preset_chooses_its_own_data_folder() {
    let resolve = |a: &[&str]| native::cli::meta_train::resolve(&parse(a)).unwrap();
    assert_eq!(
        resolve(&["--env", "ant-dir"]).data_dir,
        PathBuf::from("data")
    );
    let competent = resolve(&["--env", "ant-dir", "--data-preset", "competent"]);
    assert_eq!(competent.data_dir, PathBuf::from("data/competent"));
    let given = resolve(&["--data-preset", "competent", "--data", "mine"]);
    assert_eq!(given.data_dir, PathBuf::from("mine"));
    // The preset changes where the data is, not how the run trains.
    let default = resolve(&["--env", "ant-dir"]);
    assert_eq!(
        serde_json::to_value(&competent.macaw).unwrap(),
        serde_json::to_value(&default.macaw).unwrap()
    );
}

#[test]
fn meta_train_exports_into_its_run_folder_and_survives_plot_failures() {
    let dir = tmp("safety-train");
    let data = dir.join("data");
    make_data(&data, EnvName::CheetahDir, &[0, 1]);
    let file = dir.join("config.json");
    std::fs::write(
        &file,
        serde_json::to_string(&dir_config(dir.join("nowhere"))).unwrap(),
    )
    .unwrap();
    let not_a_font = dir.join("not-a-font.ttf");
    std::fs::write(&not_a_font, b"this is not a TrueType font").unwrap();
    let run = dir.join("run");
    // A chart that cannot be written (its path is a folder) must not stop the run either.
    std::fs::create_dir_all(run.join("losses.png")).unwrap();
    let models = native::mujoco::default_models_dir();
    // Run from an empty folder: nothing may appear outside the run folder (no models/).
    let o = native_in(
        Some(&dir),
        &[
            "--models-dir",
            s(&models),
            "meta-train",
            "--config",
            s(&file),
            "--data",
            s(&data),
            "--run",
            s(&run),
        ],
        &[("MACAW_PLOT_FONT", s(&not_a_font))],
    );
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    // The unusable font is reported once and another one draws the charts.
    assert_eq!(t.matches("is not a usable TrueType font").count(), 1, "{t}");
    assert!(run.join("returns.png").is_file(), "{t}");
    // The chart that could not be written is a warning, given once.
    assert!(t.contains("warning: no plot"), "{t}");
    assert_eq!(t.matches("warning: no plot").count(), 1, "warned once: {t}");
    assert!(run.join("checkpoint.safetensors").is_file());
    let model = run.join("export/model.safetensors");
    assert!(model.is_file(), "{t}");
    assert!(run.join("export/batches/task-0.safetensors").is_file());
    assert!(!dir.join("models").exists(), "nothing written to models/");

    // export refuses to replace that model without --force.
    let before = std::fs::read(&model).unwrap();
    let o = native(&["export", "--run", s(&run)]);
    fails_with(&o, "--force");
    let o = native(&["export", "--run", s(&run), "--force"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(&model).unwrap(),
        before,
        "same checkpoint, same model"
    );
}

#[test]
fn eval_says_which_default_model_it_uses() {
    let dir = tmp("safety-eval");
    let committed = Path::new(COMMITTED_MODEL);
    // Neither exists: the error names the standard run's export.
    let o = native_in(Some(&dir), &["eval", "--data", "nodata"], &[]);
    fails_with(&o, "runs/cheetah-vel-macaw-seed0/export/model.safetensors");
    // Only the committed model: that one.
    std::fs::create_dir_all(dir.join("models/cheetah-vel")).unwrap();
    std::fs::copy(committed, dir.join("models/cheetah-vel/model.safetensors")).unwrap();
    let o = native_in(Some(&dir), &["eval", "--data", "nodata"], &[]);
    assert!(
        text(&o).contains("model: models/cheetah-vel/model.safetensors"),
        "{}",
        text(&o)
    );
    // The standard run's export beside it: the export.
    let export = dir.join("runs/cheetah-vel-macaw-seed0/export");
    std::fs::create_dir_all(&export).unwrap();
    std::fs::copy(committed, export.join("model.safetensors")).unwrap();
    let o = native_in(Some(&dir), &["eval", "--data", "nodata"], &[]);
    assert!(
        text(&o).contains("model: runs/cheetah-vel-macaw-seed0/export/model.safetensors"),
        "{}",
        text(&o)
    );
    // Without --tasks: the committed model predates the field, so the family's split...
    assert!(
        text(&o).contains("(the family's test split; --tasks chooses others)"),
        "{}",
        text(&o)
    );
    // ... and a model that knows its run's test tasks uses those.
    let bytes = std::fs::read(committed).unwrap();
    let mut model =
        macaw_core::model_file::from_bytes::<macaw_core::Cpu>(&bytes, &Default::default()).unwrap();
    model.info.test_tasks = Some(vec![2, 7]);
    let own = dir.join("own.safetensors");
    std::fs::write(&own, macaw_core::model_file::to_bytes(&model)).unwrap();
    let o = native_in(
        Some(&dir),
        &["eval", "--data", "nodata", "--model", s(&own)],
        &[],
    );
    assert!(
        text(&o).contains("tasks: 2,7 (the model's test tasks; --tasks chooses others)"),
        "{}",
        text(&o)
    );
}

#[derive(Parser)]
struct WrapPearl {
    #[command(flatten)]
    args: native::cli::pearl_train::PearlTrainArgs,
}

#[test]
fn pearl_config_files_and_flags_merge() {
    use native::cli::pearl_train::resolve;
    use native::pearl::train::PearlTrainConfig;
    let dir = tmp("safety-pearl-config");
    let mut cfg = PearlTrainConfig::new(
        EnvName::CheetahDir,
        native::train::Preset::Smoke,
        dir.join("nowhere"),
        3,
    );
    cfg.pearl.tasks_per_step = 2;
    let file = dir.join("config.json");
    std::fs::write(&file, serde_json::to_string(&cfg).unwrap()).unwrap();
    let parse = |extra: &[&str]| {
        let mut v = vec!["pearl-train", "--config", s(&file)];
        v.extend_from_slice(extra);
        WrapPearl::try_parse_from(v).unwrap().args
    };
    assert_eq!(resolve(&parse(&[])).unwrap(), cfg);
    let c = resolve(&parse(&[
        "--seed",
        "9",
        "--data",
        "elsewhere",
        "--preset",
        "default",
    ]))
    .unwrap();
    assert_eq!(c.env, "cheetah-dir");
    assert_eq!(c.seed, 9);
    assert_eq!(c.data_dir, PathBuf::from("elsewhere"));
    assert_eq!(c.steps, 10_000);
    let err = resolve(&parse(&["--env", "cheetah-vel"])).unwrap_err();
    assert!(err.to_string().contains("disagrees"), "{err}");
    let mut v: serde_json::Value = serde_json::to_value(&cfg).unwrap();
    v["pearl"]["lr_typo"] = serde_json::json!(1e-3);
    std::fs::write(&file, v.to_string()).unwrap();
    let err = resolve(&parse(&[])).unwrap_err();
    assert!(format!("{err:#}").contains("lr_typo"), "{err:#}");
    // A bad number is a named error.
    cfg.pearl.lr = 0.0;
    std::fs::write(&file, serde_json::to_string(&cfg).unwrap()).unwrap();
    let err = resolve(&parse(&[])).unwrap_err();
    assert!(format!("{err:#}").contains("lr"), "{err:#}");
}
