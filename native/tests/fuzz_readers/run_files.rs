//! Fuzz targets for the text files of a run folder: `config.json` as `meta-train --config`
//! and `--resume` read it (a [`TrainConfig`], then `validate`), PEARL's `config.json`
//! ([`PearlTrainConfig`]), the collectors' SAC and TD3 settings, and `steps.csv` /
//! `eval.csv` as a resume reads them ([`kept_logs`]).
//!
//! Configurations: every input parses to an error or to a configuration whose `validate`
//! answers without panicking; one that validates writes back to the same configuration, and
//! when its networks are small its model initialises and adapts on a batch to finite actions
//! or to an error. Logs: a resume keeps exactly the rows of the run's cadence up to its
//! checkpoint, or refuses the file.

use std::path::{Path, PathBuf};

use macaw_core::{Adapter, HostBatch};
use native::envs::EnvName;
use native::pearl::train::PearlTrainConfig;
use native::rl::sac::SacConfig;
use native::rl::td3::Td3Config;
use native::train::read_config_file;
use native::train::{
    initial_model, kept_logs, write_rows, EvalRow, LogCadence, Preset, StepRow, TrainConfig,
    Variant,
};
use proptest::prelude::*;

use super::fuzz_support::*;
use super::tmp_dir;

// ---------------------------------------------------------------------------------------
// Configurations.

/// A MACAW configuration of small networks, so that an accepted one can be built and used.
fn train_config() -> TrainConfig {
    let mut c = TrainConfig::new(
        EnvName::CheetahVel,
        Preset::Smoke,
        Variant::Macaw,
        PathBuf::from("data"),
        3,
    );
    c.macaw.net.hidden = vec![8, 8];
    c.macaw.net.head_hidden = vec![4];
    c.macaw.net.latent_dim = 8;
    c
}

/// Values a number of a configuration may be set to: zero, negative, tiny, huge, fractional.
fn json_number() -> impl Strategy<Value = serde_json::Value> {
    prop::sample::select(vec![
        serde_json::json!(0),
        serde_json::json!(1),
        serde_json::json!(-1),
        serde_json::json!(2),
        serde_json::json!(0.5),
        serde_json::json!(1.0),
        serde_json::json!(-0.0),
        serde_json::json!(1e-300),
        serde_json::json!(1e300),
        serde_json::json!(100_000),
        serde_json::json!(u64::from(u32::MAX)),
        serde_json::json!(u64::MAX),
        serde_json::json!(-1e9),
    ])
}

/// The numbers of a JSON document, each one place to edit.
fn numbers(v: &mut serde_json::Value) -> Vec<&mut serde_json::Value> {
    match v {
        serde_json::Value::Number(_) => vec![v],
        serde_json::Value::Array(a) => a.iter_mut().flat_map(numbers).collect(),
        serde_json::Value::Object(o) => o.values_mut().flat_map(numbers).collect(),
        _ => Vec::new(),
    }
}

/// A valid JSON document with some of its numbers replaced: it still parses as JSON, so the
/// case reaches the configuration's own checks.
fn numbers_edited(valid: &[u8], edits: &[(Pos, serde_json::Value)]) -> Vec<u8> {
    let mut doc: serde_json::Value = serde_json::from_slice(valid).unwrap();
    for (p, value) in edits {
        let mut places = numbers(&mut doc);
        let k = p.of(places.len());
        *places[k] = value.clone();
    }
    serde_json::to_vec_pretty(&doc).unwrap()
}

fn number_edits() -> impl Strategy<Value = Vec<(Pos, serde_json::Value)>> {
    prop::collection::vec((pos(), json_number()), 1..4)
}

fn train_config_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| serde_json::to_vec_pretty(&train_config()).unwrap())
}

/// Networks this small are built and adapted in a test case.
fn small_networks(c: &TrainConfig) -> bool {
    let n = &c.macaw.net;
    n.hidden.len() <= 3
        && n.head_hidden.len() <= 3
        && n.hidden.iter().chain(&n.head_hidden).all(|&w| w <= 32)
        && n.latent_dim <= 32
        && c.macaw.inner.steps <= 4
}

/// A small batch of Cheetah-Vel's sizes, the same in every case.
fn batch() -> HostBatch {
    let env = EnvName::CheetahVel;
    let (o, a, n) = (env.obs_dim(), env.act_dim(), 6);
    let wave = |len: usize, scale: f32| -> Vec<f32> {
        (0..len)
            .map(|i| scale * ((i as f32) * 0.37).sin())
            .collect()
    };
    HostBatch {
        obs_dim: o,
        act_dim: a,
        len: n,
        obs: wave(n * o, 1.0),
        actions: wave(n * a, 0.9),
        mc_return: wave(n, 5.0),
        terminal_obs: wave(n * o, 0.5),
        terminal_discount: vec![0.5; n],
    }
}

fn read_train_config(bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = tmp_dir("train-config").join("config.json");
    std::fs::write(&path, bytes).unwrap();
    let Ok(config) = read("read_config_file", || read_config_file(&path))? else {
        return Ok(());
    };
    if read("TrainConfig::validate", || config.validate())?.is_err() {
        return Ok(());
    }
    let again: TrainConfig =
        serde_json::from_str(&serde_json::to_string(&config).unwrap()).unwrap();
    prop_assert_eq!(&again, &config, "an accepted config writes back to itself");
    if config.env_name().ok() == Some(EnvName::CheetahVel)
        && config.variant == Variant::Macaw
        && small_networks(&config)
    {
        let made = read("initial_model", || initial_model(&config))?;
        if let Ok(model) = made {
            let adapted = read("Adapter::adapt", || Adapter::new(model).adapt(&batch()))?;
            if let Ok(mut actor) = adapted {
                if let Ok(a) = actor.act(&batch().obs[..EnvName::CheetahVel.obs_dim()]) {
                    prop_assert!(a.iter().all(|v| v.is_finite()), "actions {:?}", a);
                }
            }
        }
    }
    Ok(())
}

fn pearl_config_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let c = PearlTrainConfig::new(EnvName::CheetahVel, Preset::Smoke, PathBuf::from("d"), 1);
        serde_json::to_vec_pretty(&c).unwrap()
    })
}

fn read_pearl_config(bytes: &[u8]) -> Result<(), TestCaseError> {
    let parsed = read("PearlTrainConfig", || {
        serde_json::from_slice::<PearlTrainConfig>(bytes)
    })?;
    if let Ok(c) = parsed {
        if read("PearlTrainConfig::validate", || c.validate())?.is_ok() {
            let again: PearlTrainConfig =
                serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
            prop_assert_eq!(again, c);
        }
    }
    Ok(())
}

fn agent_config_bytes(td3: bool) -> Vec<u8> {
    if td3 {
        serde_json::to_vec(&Td3Config::default()).unwrap()
    } else {
        serde_json::to_vec(&SacConfig::default()).unwrap()
    }
}

fn read_agent_config(td3: bool, bytes: &[u8]) -> Result<(), TestCaseError> {
    if td3 {
        if let Ok(c) = read("Td3Config", || serde_json::from_slice::<Td3Config>(bytes))? {
            let _ = read("Td3Config::validate", || c.validate())?;
        }
    } else if let Ok(c) = read("SacConfig", || serde_json::from_slice::<SacConfig>(bytes))? {
        let _ = read("SacConfig::validate", || c.validate())?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Logs.

const CADENCE: LogCadence = LogCadence {
    log_every: 10,
    eval_every: 30,
    steps: 200,
};
/// The checkpoint a resume starts from; the logs run past it to step 120.
const START: u64 = 90;

fn steps_csv() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let rows: Vec<StepRow> = (1..=12)
            .map(|k| StepRow {
                step: 10 * k,
                value_inner: 0.25 * k as f64,
                policy_inner: -1.5,
                value_outer: 2e-3,
                policy_outer: 7.0,
                seconds: 0.5 * k as f64,
            })
            .collect();
        csv_bytes("steps-valid", &rows)
    })
}

fn eval_csv() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let rows: Vec<EvalRow> = (0..=4)
            .map(|k| EvalRow {
                step: 30 * k,
                adapted: -100.0 + k as f64,
                unadapted: -250.5,
                adapted_success: None,
                unadapted_success: (k % 2 == 0).then_some(0.25),
            })
            .collect();
        csv_bytes("eval-valid", &rows)
    })
}

fn csv_bytes<T: serde::Serialize>(target: &str, rows: &[T]) -> Vec<u8> {
    let path = tmp_dir(target).join("rows.csv");
    write_rows(&path, rows).unwrap();
    std::fs::read(&path).unwrap()
}

fn resume_logs(dir: &Path, steps: &[u8], evals: &[u8]) -> Result<(), TestCaseError> {
    std::fs::write(dir.join("steps.csv"), steps).unwrap();
    std::fs::write(dir.join("eval.csv"), evals).unwrap();
    let kept = read("kept_logs", || {
        kept_logs(dir, START, true, CADENCE, |r: &StepRow| r.step)
    })?;
    if let Ok((s, e)) = kept {
        let s: Vec<u64> = s.iter().map(|r| r.step).collect();
        let e: Vec<u64> = e.iter().map(|r| r.step).collect();
        prop_assert_eq!(s, (1..=9).map(|k| 10 * k).collect::<Vec<u64>>());
        prop_assert_eq!(e, vec![0, 30, 60, 90]);
    }
    Ok(())
}

#[test]
fn valid_run_files_read_back() {
    let c = read_config_file(&{
        let p = tmp_dir("train-config-valid").join("config.json");
        std::fs::write(&p, train_config_bytes()).unwrap();
        p
    })
    .unwrap();
    assert_eq!(c, train_config());
    c.validate().unwrap();
    let model = initial_model(&c).unwrap();
    let mut actor = Adapter::new(model).adapt(&batch()).unwrap();
    let a = actor
        .act(&batch().obs[..EnvName::CheetahVel.obs_dim()])
        .unwrap();
    assert!(a.iter().all(|v| v.is_finite()));
    serde_json::from_slice::<PearlTrainConfig>(pearl_config_bytes())
        .unwrap()
        .validate()
        .unwrap();
    for td3 in [false, true] {
        read_agent_config(td3, &agent_config_bytes(td3)).unwrap();
    }
    let dir = tmp_dir("logs-valid");
    let (s, e) = {
        std::fs::write(dir.join("steps.csv"), steps_csv()).unwrap();
        std::fs::write(dir.join("eval.csv"), eval_csv()).unwrap();
        kept_logs(&dir, START, true, CADENCE, |r: &StepRow| r.step).unwrap()
    };
    assert_eq!((s.len(), e.len()), (9, 4));
    assert_eq!(e[3].unadapted_success, None);
    assert_eq!(e[2].unadapted_success, Some(0.25));
}

proptest! {
    #![proptest_config(config("run_config", 512))]

    #[test]
    fn train_config_arbitrary_bytes(bytes in arbitrary_bytes()) {
        read_train_config(&bytes)?;
    }

    /// Numbers replaced, bits flipped, text cut or inserted: into `validate` and beyond.
    #[test]
    fn train_config_mutated(ms in mutations()) {
        read_train_config(&mutated(train_config_bytes(), &ms))?;
    }

    /// Numbers replaced in valid JSON: every case reaches `validate`, and those that pass it
    /// build and adapt a model.
    #[test]
    fn train_config_numbers_edited(es in number_edits()) {
        read_train_config(&numbers_edited(train_config_bytes(), &es))?;
    }

    #[test]
    fn pearl_config_numbers_edited(es in number_edits()) {
        read_pearl_config(&numbers_edited(pearl_config_bytes(), &es))?;
    }

    #[test]
    fn agent_config_numbers_edited(td3 in any::<bool>(), es in number_edits()) {
        read_agent_config(td3, &numbers_edited(&agent_config_bytes(td3), &es))?;
    }

    #[test]
    fn pearl_config_mutated(ms in mutations()) {
        read_pearl_config(&mutated(pearl_config_bytes(), &ms))?;
    }

    #[test]
    fn agent_config_mutated(td3 in any::<bool>(), ms in mutations()) {
        read_agent_config(td3, &mutated(&agent_config_bytes(td3), &ms))?;
    }
}

proptest! {
    #![proptest_config(config("run_logs", 512))]

    #[test]
    fn logs_arbitrary_bytes(bytes in arbitrary_bytes(), which in any::<bool>()) {
        let dir = tmp_dir("logs");
        if which {
            resume_logs(&dir, &bytes, eval_csv())?;
        } else {
            resume_logs(&dir, steps_csv(), &bytes)?;
        }
    }

    #[test]
    fn logs_mutated(ms in mutations(), which in any::<bool>()) {
        let dir = tmp_dir("logs");
        if which {
            resume_logs(&dir, &mutated(steps_csv(), &ms), eval_csv())?;
        } else {
            resume_logs(&dir, steps_csv(), &mutated(eval_csv(), &ms))?;
        }
    }
}
