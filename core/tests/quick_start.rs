//! End to end on the synthetic family with a fixed seed: the README's 5-second check
//! (`examples/quick_start.rs`, included here, so the test runs the example's own code).
//! After meta-training, the adapted policy beats the unadapted meta-policy and a multi-task
//! policy trained on the same data.

use macaw_core::synthetic::QuickStart;

#[path = "../examples/quick_start.rs"]
#[allow(dead_code)] // the example's `main`
mod example;

#[test]
fn adapted_policy_beats_unadapted_and_multitask() {
    let mut steps = 0;
    let report = example::quick_start(&QuickStart::default(), |_| steps += 1).unwrap();
    assert_eq!(
        steps,
        QuickStart::default().meta_steps,
        "progress sees every meta-step"
    );
    // Returns are minus the summed distance to the goal over 20 steps: standing still at the
    // start scores -20, walking straight to the goal about -5.5.
    let margin = 5.0;
    assert!(report.adapted > report.unadapted + margin, "{report:?}");
    assert!(report.adapted > report.multitask + margin, "{report:?}");
    assert!(
        report.adapted_per_task.iter().all(|r| *r > -16.0),
        "every held-out goal is approached: {report:?}"
    );
}
