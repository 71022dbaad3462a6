//! End to end on the synthetic family with a fixed seed: after meta-training, the adapted
//! policy beats the unadapted meta-policy and a multi-task policy trained on the same data.

use macaw_core::synthetic::QuickStart;

#[test]
fn adapted_policy_beats_unadapted_and_multitask() {
    let report = QuickStart::default().run(|_| {}).unwrap();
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
