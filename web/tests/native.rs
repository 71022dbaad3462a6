//! The shared tests natively, plus native-only checks: the fixture still matches what the
//! core computes, and the conformance batch layout reads.
#![cfg(not(target_family = "wasm"))]

mod common;

use macaw_core::conformance::batch_file as conformance_batch_file;
use macaw_core::{Cpu, TaskBatch};
use macaw_web::{batch_file, MacawPolicy};

shared_tests!(test);

/// How closely recomputed actions must match the stored native ones. The stored numbers come
/// from one machine; another CPU may pick other SIMD kernels (AVX-512, AVX2) for the matrix
/// products and so another summation order, which moves the small model's actions by about
/// 1e-7 and the Cheetah model's (its weight transforms amplify rounding) by up to about
/// 1e-5. A change to the mathematics of adaptation moves them by more: a 1 % change of the
/// value loss's derivative moved them by 3.8e-5 and 1.1e-3.
const FIXTURE_TOL: f32 = 1e-5;
const CHEETAH_TOL: f32 = 1e-4;

#[test]
fn fixture_is_current() {
    // The stored expectations are native results; recomputing them must give the same
    // numbers (if not, the core changed: rerun `cargo run -p macaw-web --example make_fixture`).
    let e = common::expected();
    let mut p = common::load();
    common::assert_close(
        &common::actions(&mut p, &e.obs),
        &e.meta,
        FIXTURE_TOL,
        "meta",
    );
    p.adapt_batch_file(common::BATCH, 0).unwrap();
    common::assert_close(
        &common::actions(&mut p, &e.obs),
        &e.adapted,
        FIXTURE_TOL,
        "adapted",
    );
    p.set_inner_steps(2).unwrap();
    p.adapt_batch_file(common::BATCH, 0).unwrap();
    common::assert_close(
        &common::actions(&mut p, &e.obs),
        &e.adapted_k2,
        FIXTURE_TOL,
        "k2",
    );
}

#[test]
fn fixture_is_small() {
    let total = common::MODEL.len() + common::BATCH.len() + common::EXPECTED.len();
    assert!(total < 1 << 20, "fixtures take {total} bytes");
}

#[test]
fn conformance_batch_layout_reads() {
    let b = batch_file::read(common::BATCH, 0, 2, 2).unwrap();
    let other = macaw_core::HostBatch {
        mc_return: b.mc_return.iter().map(|r| r + 1.0).collect(),
        ..b.clone()
    };
    let device = Default::default();
    let inner = TaskBatch::<Cpu>::from_host(&[other.clone(), b.clone()], &device).unwrap();
    let bytes = conformance_batch_file(&inner, &inner).to_bytes();
    assert_eq!(batch_file::read(&bytes, 1, 2, 2).unwrap(), b);
    assert_eq!(batch_file::read(&bytes, 0, 2, 2).unwrap(), other);
    let e = common::expected();
    let mut p = common::load();
    p.adapt_batch_file(&bytes, 1).unwrap();
    common::assert_close(
        &common::actions(&mut p, &e.obs),
        &e.adapted,
        FIXTURE_TOL,
        "adapted",
    );
    assert!(p.adapt_batch_file(&bytes, 2).is_err());
}

#[test]
fn single_transition_batch_is_an_error_or_finite() {
    // One transition: the batch standard deviation of the advantages is degenerate; the
    // result must be an error or a finite policy, never a panic.
    let b = batch_file::read(common::BATCH, 0, 2, 2).unwrap();
    let mut p = common::load();
    match p.adapt(
        &b.obs[..2],
        &b.actions[..2],
        &b.mc_return[..1],
        &b.terminal_obs[..2],
        &b.terminal_discount[..1],
    ) {
        Ok(_) => assert!(p.act(&[0.1, 0.2]).unwrap().iter().all(|v| v.is_finite())),
        Err(e) => assert!(!e.message().is_empty()),
    }
}

#[test]
fn cheetah_default_config() {
    let (load_ms, adapt_ms, act_us) = common::cheetah_default_config();
    println!("native: load {load_ms:.1} ms, adapt {adapt_ms:.2} ms, act {act_us:.2} us");
}

#[test]
fn random_init_takes_a_config() {
    let cfg =
        r#"{"net": {"hidden": [8], "head_hidden": [4], "latent_dim": 4}, "inner": {"steps": 3}}"#;
    let p = MacawPolicy::random_init("tiny", 3, 1, 1, Some(cfg.into())).unwrap();
    assert_eq!(p.inner_steps(), 3);
    assert_eq!((p.obs_dim(), p.act_dim()), (3, 1));
    assert_eq!(
        MacawPolicy::random_init("tiny", 3, 1, 1, Some(" ".into()))
            .unwrap()
            .inner_steps(),
        1
    );
}

#[test]
fn episodes_match_core_task_buffer() {
    // adapt_episodes must equal adapting on the core's TaskBuffer of the same trajectories.
    use macaw_core::synthetic::PointGoal;
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(2, 3, 0.99, 11);
    let h = family.horizon;
    let trajs = buf.len() / h;
    let lasts: Vec<f32> = (0..trajs)
        .flat_map(|e| buf.terminal_obs[e * h * 2..e * h * 2 + 2].to_vec())
        .collect();
    let e = common::expected();
    let mut p = common::load();
    p.adapt_episodes(
        &buf.obs,
        &buf.actions,
        &buf.rewards,
        &lasts,
        &vec![h as u32; trajs],
        &vec![0; trajs],
    )
    .unwrap();
    let got = common::actions(&mut p, &e.obs);
    let all: Vec<usize> = (0..buf.len()).collect();
    p.adapt_host(&buf.gather(&all)).unwrap();
    common::assert_close(&got, &common::actions(&mut p, &e.obs), 0.0, "episodes");
}

#[test]
fn cheetah_reference_is_current() {
    // The page's wasm-vs-native checks (e2e/page.test.mjs) compare against
    // tests/fixtures/cheetah-vel.expected.json and cheetah-dir.expected.json, native actions of
    // the exported Cheetah-Vel and Cheetah-Dir models. They must still be what the models in
    // models/cheetah-vel/ and models/cheetah-dir/ give (if not, rerun
    // `cargo run --release -p macaw-web --example cheetah_reference [models/cheetah-dir 1]`).
    for family in ["cheetah-vel", "cheetah-dir"] {
        check_cheetah_reference(family);
    }
}

fn check_cheetah_reference(family: &str) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let Ok(model) = std::fs::read(root.join(format!("models/{family}/model.safetensors"))) else {
        println!("no models/{family}/model.safetensors: nothing to check");
        return;
    };
    let path = root.join(format!("web/tests/fixtures/{family}.expected.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; write it with `cargo run --release -p macaw-web --example cheetah_reference models/{family} <task>`",
            path.display()
        )
    });
    let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
    let rows = |k: &str| -> Vec<f32> {
        reference[k]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as f32)
            })
            .collect()
    };
    assert_eq!(
        reference["modelBytes"].as_u64(),
        Some(model.len() as u64),
        "{} is for another model: rerun the cheetah_reference example",
        path.display()
    );
    let batch = std::fs::read(root.join(reference["batch"].as_str().unwrap())).unwrap();
    let obs = rows("obs");
    let mut p = MacawPolicy::new(&model).unwrap();
    common::assert_close(
        &common::actions(&mut p, &obs),
        &rows("meta"),
        CHEETAH_TOL,
        "meta",
    );
    p.adapt_batch_file(&batch, 0).unwrap();
    common::assert_close(
        &common::actions(&mut p, &obs),
        &rows("adapted"),
        CHEETAH_TOL,
        "adapted",
    );
}
