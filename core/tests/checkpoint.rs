//! A meta-training run resumed from a checkpoint continues exactly as the uninterrupted run.

mod common;

use macaw_core::batch::TaskBatch;
use macaw_core::config::PolicyLoss;
use macaw_core::{checkpoint, Cpu, MacawConfig, MacawModel, MetaLearner};

fn batches(step: u64) -> (TaskBatch<Cpu>, TaskBatch<Cpu>) {
    (
        common::random_batch(10 + step, 2, 9, 3, 2),
        common::random_batch(20 + step, 2, 8, 3, 2),
    )
}

fn learner(config: MacawConfig) -> (MacawModel<Cpu>, MetaLearner<Cpu>) {
    let model =
        MacawModel::<Cpu>::init("test-env", 3, 2, config.clone(), 3, &Default::default()).unwrap();
    let learner = MetaLearner::new(model.layout.clone(), config, model.params.clone()).unwrap();
    (model, learner)
}

#[test]
fn resumed_run_equals_uninterrupted_run() {
    let (model, mut a) = learner(common::small_config());
    let (mut b_bytes, mut reports_a) = (None, Vec::new());
    for step in 0..4 {
        let (i, o) = batches(step);
        reports_a.push(a.step(&i, &o).unwrap());
        if step == 1 {
            b_bytes = Some(checkpoint::to_bytes(&model.info, &a));
        }
    }
    let (info, mut b) =
        checkpoint::from_bytes::<Cpu>(&b_bytes.unwrap(), &Default::default()).unwrap();
    assert_eq!(info.train_steps, 2);
    assert_eq!(b.optimizer.step, 2);
    for step in 2..4 {
        let (i, o) = batches(step);
        let r = b.step(&i, &o).unwrap();
        assert_eq!(r, reports_a[step as usize], "step {step} report");
    }
    assert_eq!(
        a.host_params(),
        b.host_params(),
        "parameters after resuming"
    );
    assert_eq!(a.optimizer, b.optimizer, "optimiser state after resuming");
}

#[test]
fn corrupt_checkpoints_are_rejected() {
    let (model, a) = learner(common::small_config());
    let bytes = checkpoint::to_bytes(&model.info, &a);
    assert!(
        checkpoint::from_bytes::<Cpu>(&bytes[..bytes.len() - 10], &Default::default()).is_err()
    );
    let plain_model = macaw_core::model_file::to_bytes(&model);
    let err = checkpoint::from_bytes::<Cpu>(&plain_model, &Default::default()).unwrap_err();
    assert!(err.to_string().contains("not a checkpoint"), "{err}");
}

#[test]
fn meta_behaviour_cloning_trains_without_advantages() {
    let config = MacawConfig::meta_bc();
    assert_eq!(config.loss.policy_loss, PolicyLoss::MaximumLikelihood);
    let mut bad = config.clone();
    bad.net.advantage_head = true;
    assert!(
        bad.validate().is_err(),
        "maximum likelihood with an advantage head is rejected"
    );
    let mut small = common::small_config();
    small.loss.policy_loss = PolicyLoss::MaximumLikelihood;
    small.net.advantage_head = false;
    let (_, mut l) = learner(small);
    let (i, o) = batches(0);
    let r = l.step(&i, &o).unwrap();
    assert!(r.policy_outer.is_finite() && r.policy_inner.is_finite());
}
