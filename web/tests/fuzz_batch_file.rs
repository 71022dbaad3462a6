//! Fuzz target of the page's batch reader, natively: `MacawPolicy::adapt_batch_file` (the
//! safetensors container, [`macaw_web::batch_file::read`] in both layouts, then adaptation)
//! on arbitrary bytes, on the fixture's batch file with its bytes mutated and with its tensors
//! edited (shapes, values, names, task counts). Every input must give an error or an adapted
//! policy that acts finitely on the batch's first observation; a failed call leaves the
//! policy as it was. Seeded like
//! the core's targets (`MACAW_FUZZ_CASES`, `MACAW_FUZZ_SEED`; failures are kept under
//! `web/tests/fuzz-regressions/`).
#![cfg(not(target_family = "wasm"))]

use macaw_core::tensor_file::TensorFile;
use macaw_web::{batch_file, MacawPolicy};
use proptest::prelude::*;

mod common;
use common::{load as policy, BATCH};

#[path = "../../core/tests/fuzz_support/mod.rs"]
mod fuzz_support;
use fuzz_support::*;

/// The actions of the policy on a fixed observation.
fn probe(p: &mut MacawPolicy) -> Vec<f32> {
    let obs: Vec<f32> = (0..p.obs_dim()).map(|i| 0.1 * i as f32 - 0.3).collect();
    p.act(&obs).expect("a valid observation")
}

/// Adapts on `bytes`: an error that leaves the policy as it was, or a policy that acts
/// finitely on the batch's first observation.
fn adapt_on(bytes: &[u8], task: usize) -> Result<(), TestCaseError> {
    let mut p = policy();
    let before = probe(&mut p);
    let r = read("adapt_batch_file", || p.adapt_batch_file(bytes, task))?;
    match r {
        Ok(ms) => {
            prop_assert!(ms.is_finite(), "adapt_batch_file returned {}", ms);
            let batch = batch_file::read(bytes, task, p.obs_dim(), p.act_dim()).unwrap();
            let a = p.act(&batch.obs[..p.obs_dim()]);
            prop_assert!(
                matches!(&a, Ok(a) if a.iter().all(|v| v.is_finite())),
                "the adapted policy on the batch's first observation: {:?}",
                a
            );
        }
        Err(_) => prop_assert_eq!(
            probe(&mut p),
            before,
            "a failed adaptation changed the policy"
        ),
    }
    Ok(())
}

#[test]
fn the_fixture_batch_adapts() {
    let mut p = policy();
    let before = probe(&mut p);
    p.adapt_batch_file(BATCH, 0).unwrap();
    assert_ne!(probe(&mut p), before, "adaptation moved the actions");
    adapt_on(BATCH, 0).unwrap();
}

proptest! {
    #![proptest_config(config("web_batch_file", 256))]

    #[test]
    fn batch_file_arbitrary_bytes(bytes in arbitrary_bytes(), task in 0..3usize) {
        adapt_on(&bytes, task)?;
    }

    #[test]
    fn batch_file_mutated(ms in mutations(), task in 0..3usize) {
        adapt_on(&mutated(BATCH, &ms), task)?;
    }

    #[test]
    fn batch_file_edited(es in edits(), task in 0..3usize) {
        let file = TensorFile::from_bytes(BATCH).unwrap();
        adapt_on(&edited(&file, &es, false), task)?;
    }
}

/// Found by `batch_file_mutated`: three bytes overwritten inside one value of the batch
/// leave it finite (about 1e18), so the reader accepted it, and the adaptation gave finite
/// weights that overflow f32 in the forward pass: every later action was NaN. Adaptation now
/// tries the adapted policy on the batch's observations and refuses it.
#[test]
fn a_batch_whose_adapted_policy_overflows_is_an_error() {
    let bytes = mutated(
        BATCH,
        &[Mutation::Overwrite(
            Pos(14703592255419321768),
            vec![0, 0, 94],
        )],
    );
    let mut p = policy();
    let before = probe(&mut p);
    let err = p.adapt_batch_file(&bytes, 0).unwrap_err();
    assert!(err.message().contains("NaN or infinite action"), "{err}");
    assert_eq!(probe(&mut p), before);
}
