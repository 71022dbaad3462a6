//! The synthetic quick start, top to bottom: offline data of a task family, meta-training
//! with MACAW, then adaptation on each held-out task's data, against the unadapted
//! meta-policy and a multi-task baseline trained on the same data.
//!
//! `cargo run --release -p macaw-core --example quick_start [META_STEPS]`
//!
//! `core/tests/quick_start.rs` runs [`quick_start`] itself (this file, included as a module).
use macaw_core::batch::MetaBatch;
use macaw_core::meta::MetaReport;
use macaw_core::synthetic::{QuickStart, QuickStartReport};
use macaw_core::MacawError;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    macaw_core::tune_allocator();
    let mut qs = QuickStart::default();
    if let Some(steps) = std::env::args().nth(1) {
        qs.meta_steps = steps.parse()?;
        qs.multitask_steps = qs.meta_steps;
    }
    let t0 = std::time::Instant::now();
    let report = quick_start(&qs, |r| {
        if r.step % 100 == 0 {
            eprintln!(
                "step {:5}  value inner {:.3} outer {:.3}  policy inner {:.3} outer {:.3}",
                r.step, r.value_inner, r.value_outer, r.policy_inner, r.policy_outer
            );
        }
    })?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    eprintln!("took {:.1}s", t0.elapsed().as_secs_f64());
    Ok(())
}

/// The whole quick start with the settings of `qs`; `progress` sees every meta-step's losses.
pub fn quick_start(
    qs: &QuickStart,
    mut progress: impl FnMut(&MetaReport),
) -> Result<QuickStartReport, MacawError> {
    // Offline data: per task, the episodes of a behaviour policy that improves over its
    // lifetime (poor to good, like a learning agent's replay buffer).
    let data = qs.offline_data();

    // The model: a value function and a policy with an advantage head, of weight-transform
    // layers; the meta-learner holds their Adam state and the learned inner step sizes.
    let (mut model, mut learner) = qs.new_model()?;
    let mut rng = qs.sampling_rng();

    // Meta-training. Each step samples `tasks_per_step` training tasks and, per task, an
    // inner batch (to adapt on) and an outer batch (to score the adapted networks on). The
    // inner loop takes gradient steps on the value regression and the advantage-weighted
    // policy loss with its advantage head; the outer loop takes one Adam step on the outer
    // losses, differentiated through the inner steps (second order).
    let mut last = MetaReport::default();
    for _ in 0..qs.meta_steps {
        let MetaBatch { inner, outer, .. } = qs.sample(&data, &mut rng)?;
        last = learner.step_host(&inner, &outer)?;
        progress(&last);
    }
    model.params = learner.params();
    model.info.train_steps = qs.meta_steps as u64;

    // The baseline, then the evaluation: on each held-out task, adapt on a batch of its
    // offline data and roll the adapted policy out; beside it the meta-policy unadapted and
    // the multi-task policy.
    let multitask = qs.multitask_baseline(&data, &model, &mut rng)?;
    qs.evaluate(&data, &model, &multitask, last, &mut rng)
}
