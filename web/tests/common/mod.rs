//! Test bodies shared by the native (`native.rs`), Node (`node.rs`) and browser
//! (`browser.rs`) test files, so the same checks run natively and in wasm. The fixture is
//! written natively by `examples/make_fixture.rs`; its expected actions are native results.

#![allow(dead_code)]

use macaw_core::tensor_file::TensorFile;
use macaw_web::{batch_file, MacawPolicy, WebError};

pub const MODEL: &[u8] = include_bytes!("../fixtures/quick.model.safetensors");
pub const BATCH: &[u8] = include_bytes!("../fixtures/quick.batch.safetensors");
pub const EXPECTED: &[u8] = include_bytes!("../fixtures/quick.expected.safetensors");

/// Agreement required between wasm and native actions.
pub const TOL: f32 = 1e-4;

pub struct Expected {
    pub obs: Vec<f32>,
    pub meta: Vec<f32>,
    pub adapted: Vec<f32>,
    pub adapted_k2: Vec<f32>,
}

pub fn expected() -> Expected {
    let f = TensorFile::from_bytes(EXPECTED).expect("expected-actions fixture");
    let get = |n: &str| f.tensors[n].data.clone();
    Expected {
        obs: get("obs"),
        meta: get("meta_actions"),
        adapted: get("adapted_actions"),
        adapted_k2: get("adapted_actions_k2"),
    }
}

pub fn load() -> MacawPolicy {
    MacawPolicy::new(MODEL).expect("fixture model loads")
}

/// Actions for every observation of the fixture, concatenated.
pub fn actions(p: &mut MacawPolicy, obs: &[f32]) -> Vec<f32> {
    obs.chunks(p.obs_dim())
        .flat_map(|o| p.act(o).expect("valid observation"))
        .collect()
}

pub fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst <= tol,
        "{what}: largest difference {worst:e} exceeds {tol:e}"
    );
}

fn expect_err<T>(r: Result<T, WebError>, needle: &str) {
    match r {
        Ok(_) => panic!("expected an error containing {needle:?}, got Ok"),
        Err(e) => assert!(
            e.message().contains(needle),
            "error {:?} does not contain {needle:?}",
            e.message()
        ),
    }
}

pub fn model_info() {
    let p = load();
    assert_eq!((p.obs_dim(), p.act_dim()), (2, 2));
    assert_eq!(p.env_id(), "point-goal");
    assert_eq!(p.inner_steps(), 1);
    assert_eq!(p.batch_size(), 64);
    assert!(p.train_steps() > 0.0);
    assert!(!p.adapted());
    assert!(p.load_ms() >= 0.0);
    assert!(p.adapt_ms().is_nan());
    let info: serde_json::Value = serde_json::from_str(&p.info_json()).unwrap();
    assert_eq!(info["obs_dim"], 2);
    assert_eq!(info["config"]["net"]["hidden"], serde_json::json!([32, 32]));
}

pub fn meta_policy_matches_native() {
    let e = expected();
    let mut p = load();
    assert_close(
        &actions(&mut p, &e.obs),
        &e.meta,
        TOL,
        "meta-policy actions",
    );
}

pub fn adapt_typed_arrays_matches_native() {
    let e = expected();
    let mut p = load();
    let b = batch_file::read(BATCH, 0, 2, 2).unwrap();
    let ms = p
        .adapt(
            &b.obs,
            &b.actions,
            &b.mc_return,
            &b.terminal_obs,
            &b.terminal_discount,
        )
        .unwrap();
    assert!(ms >= 0.0 && ms == p.adapt_ms());
    assert!(p.adapted());
    let got = actions(&mut p, &e.obs);
    assert_close(&got, &e.adapted, TOL, "adapted actions");
    // The fixture is only a test of adaptation if adapting changes the actions.
    let moved = got
        .iter()
        .zip(&e.meta)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(moved > 100.0 * TOL, "adaptation moved actions by {moved}");
}

pub fn adapt_batch_file_matches_native() {
    let e = expected();
    let mut p = load();
    p.adapt_batch_file(BATCH, 0).unwrap();
    assert_close(&actions(&mut p, &e.obs), &e.adapted, TOL, "adapted actions");
}

pub fn inner_steps_override_matches_native() {
    let e = expected();
    let mut p = load();
    p.set_inner_steps(2).unwrap();
    assert_eq!(p.inner_steps(), 2);
    p.adapt_batch_file(BATCH, 0).unwrap();
    assert_close(
        &actions(&mut p, &e.obs),
        &e.adapted_k2,
        TOL,
        "adapted actions, 2 steps",
    );
}

pub fn reset_restores_meta_policy() {
    let e = expected();
    let mut p = load();
    p.adapt_batch_file(BATCH, 0).unwrap();
    p.reset();
    assert!(!p.adapted());
    assert_close(&actions(&mut p, &e.obs), &e.meta, TOL, "after reset");
}

pub fn act_into_and_bench() {
    let e = expected();
    let mut p = load();
    let mut out = [0.0f32; 2];
    p.act_into(&e.obs[..2], &mut out).unwrap();
    assert_close(&out, &e.meta[..2], TOL, "act_into");
    let us = p.bench_act(&e.obs[..2], 100).unwrap();
    assert!(us >= 0.0 && us == p.act_us());
}

pub fn model_bytes_round_trip() {
    let e = expected();
    let mut p = load();
    let mut q = MacawPolicy::new(&p.to_bytes()).unwrap();
    let want = actions(&mut p, &e.obs);
    assert_close(&actions(&mut q, &e.obs), &want, 0.0, "round trip");
}

pub fn corrupt_models_are_errors() {
    expect_err(MacawPolicy::new(&[]), "cannot load model");
    expect_err(MacawPolicy::new(b"not a model at all"), "cannot load model");
    expect_err(MacawPolicy::new(&MODEL[..MODEL.len() / 2]), "corrupt");
    // Same length, other format name in the JSON metadata.
    let mut renamed = MODEL.to_vec();
    let at = find(&renamed, b"macaw-model").expect("format name in header");
    renamed[at + 10] = b'X';
    expect_err(MacawPolicy::new(&renamed), "unsupported format");
    // A NaN weight (the last four bytes are the end of the last tensor).
    let mut nan = MODEL.to_vec();
    let n = nan.len();
    nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    expect_err(MacawPolicy::new(&nan), "NaN");
    // A safetensors file without the MACAW metadata.
    let plain = TensorFile::from_bytes(BATCH).unwrap().to_bytes();
    expect_err(MacawPolicy::new(&plain), "not a MACAW model");
    expect_err(
        MacawPolicy::random_init("x", 2, 2, 0, Some("{\"net\": 3}".into())),
        "configuration is not valid",
    );
    expect_err(MacawPolicy::random_init("x", 0, 2, 0, None), "positive");
    expect_err(
        MacawPolicy::random_init("x", 1 << 30, 2, 0, None),
        "more than the",
    );
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

pub fn bad_inputs_are_errors() {
    let e = expected();
    let mut p = load();
    expect_err(
        p.act(&[0.0; 3]),
        "observation has 3 values, the model expects 2",
    );
    expect_err(p.act(&[]), "observation has 0 values");
    expect_err(p.act(&[0.1, f32::NAN]), "NaN");
    expect_err(p.act(&[f32::INFINITY, 0.0]), "infinite");
    expect_err(
        p.act_into(&[0.0, 0.0], &mut [0.0; 3]),
        "action buffer has 3",
    );
    expect_err(p.bench_act(&[0.0], 10), "observation has 1 values");
    expect_err(p.set_inner_steps(0), "at least 1");

    let b = batch_file::read(BATCH, 0, 2, 2).unwrap();
    let (o, a, r, t, d) = (
        &b.obs[..],
        &b.actions[..],
        &b.mc_return[..],
        &b.terminal_obs[..],
        &b.terminal_discount[..],
    );
    expect_err(
        p.adapt(&o[1..], a, r, t, d),
        "batch field obs has 127 values",
    );
    expect_err(p.adapt(o, &a[..10], r, t, d), "batch field actions");
    expect_err(p.adapt(o, a, r, &t[2..], d), "batch field terminal_obs");
    expect_err(
        p.adapt(o, a, r, t, &d[1..]),
        "batch field terminal_discount",
    );
    expect_err(p.adapt(&[], &[], &[], &[], &[]), "empty");
    let mut nan = b.mc_return.clone();
    nan[5] = f32::NAN;
    expect_err(p.adapt(o, a, &nan, t, d), "NaN");
    expect_err(p.adapt_batch_file(b"garbage", 0), "batch file");
    expect_err(p.adapt_batch_file(BATCH, 1), "task 1 was asked for");
    expect_err(p.adapt_batch_file(MODEL, 0), "not a batch file");
    let wrong = MacawPolicy::random_init("x", 3, 2, 0, None).unwrap();
    let mut wrong = wrong;
    expect_err(
        wrong.adapt_batch_file(BATCH, 0),
        "rows of 2 values, the model expects 3",
    );

    // None of that changed the policy or broke the module.
    still_unadapted_then_adapts(&mut p, &e);
}

pub fn episodes_bad_inputs_are_errors() {
    let mut p = load();
    let (o, a, r) = (noise(10, 1), noise(10, 2), noise(5, 3));
    let last = noise(4, 4);
    p.adapt_episodes(&o, &a, &r, &last, &[3, 2], &[0, 1])
        .unwrap();
    assert!(p.adapted());
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last, &[3, 3], &[0, 1]),
        "obs has 10 values, expected 12",
    );
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last, &[5, 0], &[0, 1]),
        "at least one step",
    );
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last, &[], &[]),
        "at least one step",
    );
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last[..2], &[3, 2], &[0, 1]),
        "last_obs has 2",
    );
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last, &[3, 2], &[0]),
        "terminated has 1",
    );
    let mut bad = r.clone();
    bad[0] = f32::NAN;
    expect_err(
        p.adapt_episodes(&o, &a, &bad, &last, &[3, 2], &[0, 1]),
        "rewards contains NaN",
    );
}

/// Configurations that panicked or gave NaN deep inside the core (a zero init range, Adam's
/// beta2 = 1, absurd sizes) are exceptions of `randomInit` that name the field.
pub fn bad_configurations_are_errors() {
    for (json, needle) in [
        (
            r#"{"net": {"wt_init_range": 0}}"#,
            "net.wt_init_range must be positive",
        ),
        (r#"{"net": {"wt_init_range": -0.1}}"#, "net.wt_init_range"),
        (
            r#"{"outer": {"adam": {"beta2": 1}}}"#,
            "outer.adam.beta2 must be in [0, 1)",
        ),
        (r#"{"outer": {"adam": {"beta1": 1.5}}}"#, "outer.adam.beta1"),
        (r#"{"outer": {"adam": {"eps": 0}}}"#, "outer.adam.eps"),
        (r#"{"loss": {"awr_std_eps": -1}}"#, "loss.awr_std_eps"),
        (r#"{"loss": {"target_tau": 2}}"#, "loss.target_tau"),
        (r#"{"loss": {"gamma": 1e39}}"#, "loss.gamma"),
        (
            r#"{"inner": {"steps": 100000}}"#,
            "inner.steps must be between 1 and 100",
        ),
        (
            r#"{"inner": {"batch_size": 4294967295}}"#,
            "inner.batch_size",
        ),
        (
            r#"{"outer": {"tasks_per_step": 1000000}}"#,
            "outer.tasks_per_step",
        ),
        (r#"{"net": {"hidden": [4294967295]}}"#, "net.hidden[0]"),
        (r#"{"net": {"latent_dim": 1000000}}"#, "net.latent_dim"),
    ] {
        expect_err(
            MacawPolicy::random_init("x", 2, 2, 0, Some(json.into())),
            needle,
        );
    }
}

/// A model whose parameters are finite but whose unadapted policy is not (W^wt z overflows)
/// is refused at load, not found out at the first action.
pub fn non_finite_unadapted_policy_is_an_error() {
    let mut f = TensorFile::from_bytes(MODEL).unwrap();
    for name in ["policy.body.0.w", "policy.body.0.z"] {
        f.tensors.get_mut(name).unwrap().data.fill(3e38);
    }
    expect_err(
        MacawPolicy::new(&f.to_bytes()),
        "unadapted policy has NaN or infinite",
    );
}

/// Sizes that overflow (on wasm32 the sum of the lengths [2^32 - 1, 2] wraps to 1), values
/// that are not finite, discounts outside [0, 1] and huge counts are exceptions, and none
/// of them changes the policy.
pub fn hostile_inputs_are_errors() {
    let e = expected();
    let mut p = load();
    let (o, a, r) = (noise(10, 1), noise(10, 2), noise(5, 3));
    let last = noise(4, 4);
    for lengths in [[u32::MAX, 2], [1 << 31, 1 << 31], [u32::MAX, u32::MAX]] {
        expect_err(
            p.adapt_episodes(&o, &a, &r, &last, &lengths, &[0, 1]),
            "steps in all, more than the 1048576 allowed",
        );
    }
    expect_err(
        p.adapt_episodes(&o, &a, &r, &last, &[1 << 20, 1], &[0, 1]),
        "more than the 1048576 allowed",
    );
    for (field, at) in [(0usize, 3usize), (1, 7), (3, 1)] {
        let mut v = [o.clone(), a.clone(), r.clone(), last.clone()];
        v[field][at] = if field == 3 {
            f32::NEG_INFINITY
        } else {
            f32::NAN
        };
        let names = ["obs", "actions", "rewards", "last_obs"];
        expect_err(
            p.adapt_episodes(&v[0], &v[1], &v[2], &v[3], &[3, 2], &[0, 1]),
            &format!(
                "{} contains NaN or infinite values (first at index {at})",
                names[field]
            ),
        );
    }
    let b = batch_file::read(BATCH, 0, 2, 2).unwrap();
    let mut d = b.terminal_discount.clone();
    d[3] = 50.0;
    expect_err(
        p.adapt(&b.obs, &b.actions, &b.mc_return, &b.terminal_obs, &d),
        "terminal_discount must be in [0, 1], got 50 at index 3",
    );
    let mut t = b.terminal_obs.clone();
    t[0] = f32::INFINITY;
    expect_err(
        p.adapt(&b.obs, &b.actions, &b.mc_return, &t, &b.terminal_discount),
        "NaN or infinite",
    );
    expect_err(p.set_inner_steps(101), "at most 100, got 101");
    expect_err(p.set_inner_steps(usize::MAX), "at most 100");
    assert_eq!(p.inner_steps(), 1);
    p.set_inner_steps(100).unwrap();
    assert_eq!(p.inner_steps(), 100);
    p.set_inner_steps(1).unwrap();
    expect_err(
        p.bench_act(&e.obs[..2], usize::MAX),
        "at most 10000000 iterations",
    );
    expect_err(
        p.bench_act(&e.obs[..2], 10_000_001),
        "at most 10000000 iterations",
    );
    // Finite observations so large that the policy's layers overflow: an action in
    // [-1, 1] (tanh saturates) or an error that says the action is not finite, never NaN.
    match p.act(&[f32::MAX, -f32::MAX]) {
        Ok(action) => assert!(
            action.iter().all(|v| v.is_finite() && v.abs() <= 1.0),
            "{action:?}"
        ),
        Err(e) => assert!(
            e.message().contains("action contains NaN"),
            "{}",
            e.message()
        ),
    }

    // None of that changed the policy.
    still_unadapted_then_adapts(&mut p, &e);
}

/// After rejected calls: `p` still acts as the meta-policy, and adapting on the committed
/// batch still gives the expected adapted actions.
fn still_unadapted_then_adapts(p: &mut MacawPolicy, e: &Expected) {
    assert!(!p.adapted());
    assert_close(&actions(p, &e.obs), &e.meta, TOL, "after errors");
    p.adapt_batch_file(BATCH, 0).unwrap();
    assert_close(&actions(p, &e.obs), &e.adapted, TOL, "adapt after errors");
}

/// A deterministic pseudo-random sequence in [-1, 1) (no RNG crate needed in wasm tests).
pub fn noise(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

/// A random transition batch of `n` for the given sizes.
pub fn random_batch(n: usize, obs: usize, act: usize) -> [Vec<f32>; 5] {
    [
        noise(n * obs, 1),
        noise(n * act, 2),
        noise(n, 3).iter().map(|v| 10.0 * v).collect(),
        noise(n * obs, 4),
        noise(n, 5).iter().map(|v| 0.5 + 0.5 * v).collect(),
    ]
}

/// Cheetah sizes (obs 20, act 6) with the standard configuration: adapts on 256 random
/// transitions, acts; returns (load ms, adaptation ms, act us).
pub fn cheetah_default_config() -> (f64, f64, f64) {
    let mut p = MacawPolicy::random_init("cheetah-vel", 20, 6, 0, None).unwrap();
    assert_eq!(p.batch_size(), 256);
    let [o, a, r, t, d] = random_batch(256, 20, 6);
    let ms = p.adapt(&o, &a, &r, &t, &d).unwrap();
    let act = p.act(&o[..20]).unwrap();
    assert_eq!(act.len(), 6);
    assert!(act.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
    let us = p.bench_act(&o[..20], 200).unwrap();
    (p.load_ms(), ms, us)
}

#[macro_export]
macro_rules! shared_tests {
    ($attr:meta) => {
        #[$attr]
        fn model_info() {
            common::model_info()
        }
        #[$attr]
        fn meta_policy_matches_native() {
            common::meta_policy_matches_native()
        }
        #[$attr]
        fn adapt_typed_arrays_matches_native() {
            common::adapt_typed_arrays_matches_native()
        }
        #[$attr]
        fn adapt_batch_file_matches_native() {
            common::adapt_batch_file_matches_native()
        }
        #[$attr]
        fn inner_steps_override_matches_native() {
            common::inner_steps_override_matches_native()
        }
        #[$attr]
        fn reset_restores_meta_policy() {
            common::reset_restores_meta_policy()
        }
        #[$attr]
        fn act_into_and_bench() {
            common::act_into_and_bench()
        }
        #[$attr]
        fn model_bytes_round_trip() {
            common::model_bytes_round_trip()
        }
        #[$attr]
        fn corrupt_models_are_errors() {
            common::corrupt_models_are_errors()
        }
        #[$attr]
        fn bad_inputs_are_errors() {
            common::bad_inputs_are_errors()
        }
        #[$attr]
        fn episodes_bad_inputs_are_errors() {
            common::episodes_bad_inputs_are_errors()
        }
        #[$attr]
        fn bad_configurations_are_errors() {
            common::bad_configurations_are_errors()
        }
        #[$attr]
        fn non_finite_unadapted_policy_is_an_error() {
            common::non_finite_unadapted_policy_is_an_error()
        }
        #[$attr]
        fn hostile_inputs_are_errors() {
            common::hostile_inputs_are_errors()
        }
    };
}
