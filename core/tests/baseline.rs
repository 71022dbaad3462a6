//! The multi-task baseline: one-hot task observations and fine-tuning on a test task.

use macaw_core::baseline::{with_task_one_hot, FineTuneConfig, MultiTaskLearner};
use macaw_core::batch::TaskBatch;
use macaw_core::synthetic::{PointGoal, ACT_DIM, OBS_DIM};
use macaw_core::{Cpu, MacawConfig, MacawModel};
use rand::SeedableRng;

#[test]
fn one_hot_appends_the_task_or_zeros() {
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(1, 2, 0.99, 0);
    let b = buf.gather(&[0, 3]);
    let known = with_task_one_hot(&b, Some(2), 4);
    assert_eq!(known.obs_dim, OBS_DIM + 4);
    assert_eq!(&known.obs[..6], &[b.obs[0], b.obs[1], 0.0, 0.0, 1.0, 0.0]);
    assert_eq!(
        &known.terminal_obs[6..12],
        &[b.terminal_obs[2], b.terminal_obs[3], 0.0, 0.0, 1.0, 0.0]
    );
    let unknown = with_task_one_hot(&b, None, 4);
    assert!(unknown
        .obs
        .chunks(6)
        .all(|r| r[2..].iter().all(|v| *v == 0.0)));
    unknown.validate().unwrap();
}

#[test]
fn fine_tuning_lowers_the_test_task_loss() {
    let mut config = MacawConfig::default();
    config.net.hidden = vec![32, 32];
    config.net.latent_dim = 8;
    config.net.advantage_head = false;
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(5, 20, 0.99, 1);
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let batch = with_task_one_hot(&buf.gather(&buf.uniform_indices(128, &mut rng)), None, 8);
    let model = MacawModel::<Cpu>::init(
        "point-goal",
        OBS_DIM + 8,
        ACT_DIM,
        config.clone(),
        0,
        &Default::default(),
    )
    .unwrap();
    let tb = TaskBatch::<Cpu>::from_host(&[batch], &Default::default()).unwrap();
    let ft = FineTuneConfig::default();
    let mut learner =
        MultiTaskLearner::for_fine_tuning(model.layout.clone(), config, model.params.clone(), &ft);
    let losses: Vec<f64> = (0..ft.steps).map(|_| learner.step(&tb)).collect();
    assert!(losses[ft.steps - 1] < losses[0], "losses {losses:?}");
}

#[test]
fn dropping_the_task_inputs_equals_zero_task_inputs() {
    let mut config = macaw_core::MacawConfig::multitask();
    config.net.hidden = vec![8, 8];
    let model = macaw_core::MacawModel::<macaw_core::Cpu>::init(
        "test",
        5,
        2,
        config,
        4,
        &Default::default(),
    )
    .unwrap();
    let mut full = macaw_core::Actor::meta(&model);
    let mut dropped = macaw_core::Actor::meta(&model)
        .without_trailing_inputs(3)
        .unwrap();
    assert_eq!(dropped.obs_dim(), 2);
    let obs = [0.7f32, -1.2];
    let a = full.act(&[obs[0], obs[1], 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(dropped.act(&obs).unwrap(), a);
    assert_ne!(full.act(&[obs[0], obs[1], 1.0, 0.0, 0.0]).unwrap(), a);
    assert!(macaw_core::Actor::meta(&model)
        .without_trailing_inputs(5)
        .is_err());
}
