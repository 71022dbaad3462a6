//! Adaptation lowers the inner losses, the actor equals the tensor forward pass, and the
//! adapted networks do not touch the meta-parameters.

use burn::tensor::{Tensor, TensorData};
use macaw_core::adapt::{adapt, advantages, policy_inner_grads, AdaptOptions, InitialStates};
use macaw_core::batch::TaskBatch;
use macaw_core::losses;
use macaw_core::nets::{self, PolicyState};
use macaw_core::params::scalar;
use macaw_core::synthetic::{PointGoal, ACT_DIM, OBS_DIM};
use macaw_core::{Actor, Cpu, MacawConfig, MacawModel};
use rand::SeedableRng;

fn setup(config: MacawConfig) -> (MacawModel<Cpu>, TaskBatch<Cpu>) {
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(3, 30, config.loss.gamma, 5);
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let batch = buf.gather(&buf.uniform_indices(256, &mut rng));
    let model = MacawModel::<Cpu>::init(
        "point-goal",
        OBS_DIM,
        ACT_DIM,
        config,
        11,
        &Default::default(),
    )
    .unwrap();
    let tb = TaskBatch::from_host(&[batch], &Default::default()).unwrap();
    (model, tb)
}

#[test]
fn adaptation_lowers_inner_losses() {
    let (model, batch) = setup(MacawConfig::default());
    let (layout, config) = (&model.layout, model.config());
    let adapted = adapt(
        layout,
        config,
        &model.params,
        &InitialStates::new(layout, &model.params),
        &batch,
        AdaptOptions {
            adapt_head: true,
            ..Default::default()
        },
    );
    let v_before = scalar(adapted.losses.value[0].clone());
    let v_after = scalar(losses::mse(
        nets::value(layout, &adapted.value.thetas(), batch.obs.clone()),
        batch.mc_return.clone(),
    ));
    assert!(v_after < v_before, "value loss {v_before} -> {v_after}");
    let adv = advantages(layout, &adapted.value.thetas(), &batch);
    let p_before = scalar(adapted.losses.policy[0].clone());
    let (p_after, _, _) = policy_inner_grads(
        layout,
        config,
        &model.params,
        &adapted.policy,
        adv,
        &batch,
        false,
    );
    let p_after = scalar(p_after);
    assert!(p_after < p_before, "policy loss {p_before} -> {p_after}");
}

#[test]
fn more_inner_steps_lower_the_value_loss_further() {
    let mut config = MacawConfig::default();
    config.inner.steps = 3;
    let (model, batch) = setup(config);
    let adapted = adapt(
        &model.layout,
        model.config(),
        &model.params,
        &InitialStates::new(&model.layout, &model.params),
        &batch,
        AdaptOptions {
            adapt_head: true,
            ..Default::default()
        },
    );
    let l: Vec<f64> = adapted
        .losses
        .value
        .iter()
        .map(|t| scalar(t.clone()))
        .collect();
    assert!(l[0] > l[1] && l[1] > l[2], "value losses per step {l:?}");
}

#[test]
fn actor_matches_tensor_forward_and_meta_params_are_untouched() {
    let (model, batch) = setup(MacawConfig::default());
    let before = model.params.to_host();
    let adapted = adapt(
        &model.layout,
        model.config(),
        &model.params,
        &InitialStates::new(&model.layout, &model.params),
        &batch,
        AdaptOptions {
            adapt_head: true,
            ..Default::default()
        },
    );
    assert_eq!(
        before,
        model.params.to_host(),
        "adaptation must not mutate the model"
    );
    let mut actor = Actor::from_thetas(&model.layout, &adapted.policy.body.thetas(), 0);
    let obs = [0.3f32, -0.7];
    let x = Tensor::<Cpu, 3>::from_data(
        TensorData::new(obs.to_vec(), [1, 1, 2]),
        &Default::default(),
    );
    let (mean, _) = nets::policy_mean(&model.layout, &adapted.policy.body.thetas(), x);
    let expected: Vec<f32> = mean.into_data().to_vec().unwrap();
    let got = actor.act(&obs).unwrap();
    for (a, b) in got.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-5, "{got:?} vs {expected:?}");
    }
    let meta = Actor::meta(&model).act(&obs).unwrap();
    assert_ne!(meta, got, "adaptation changed the policy");
    let state = PolicyState::initial(&model.layout, &model.params);
    assert_eq!(
        Actor::from_thetas(&model.layout, &state.body.thetas(), 0),
        Actor::meta(&model)
    );
}

#[test]
fn actor_rejects_bad_observations() {
    let (model, _) = setup(MacawConfig::default());
    let mut actor = Actor::meta(&model);
    assert!(actor.act(&[0.1]).unwrap_err().to_string().contains("size"));
    assert!(actor
        .act(&[f32::NAN, 0.0])
        .unwrap_err()
        .to_string()
        .contains("NaN"));
}

/// The soft update of the target network mixes raw parameters (z, W^wt, b^wt); its theta
/// must equal W_t z_t + b_t built from materialised raw parameters.
#[test]
fn target_mix_equals_materialised_raw_parameters() {
    use macaw_core::nets::MlpState;
    // Large steps, so that mixing theta instead of the raw parameters would be visibly wrong.
    let mut config = MacawConfig::default();
    config.inner.step_size_init = 1.0;
    let (model, batch) = setup(config);
    let (layout, params) = (&model.layout, &model.params);
    let adapted = adapt(
        layout,
        model.config(),
        params,
        &InitialStates::new(layout, params),
        &batch,
        AdaptOptions::default(),
    );
    let v0 = MlpState::initial(&layout.value, params);
    let tau = 0.1;
    let target = v0.mix(&adapted.value, tau, &layout.value);
    for (i, spec) in layout.value.layers.iter().enumerate() {
        let raw0 = v0.layers[i].raw(spec, params, 1);
        let raw1 = adapted.value.layers[i].raw(spec, params, 1);
        let mixed: Vec<Tensor<Cpu, 3>> = raw0
            .iter()
            .zip(&raw1)
            .map(|((_, a), (_, b))| a.clone().mul_scalar(1.0 - tau) + b.clone().mul_scalar(tau))
            .collect();
        // z [1, 1, c], W [1, P, c], b [1, 1, P]: theta = z W^T + b.
        let theta = mixed[0].clone().matmul(mixed[1].clone().swap_dims(1, 2)) + mixed[2].clone();
        let expected: Vec<f32> = theta.into_data().to_vec().unwrap();
        let got: Vec<f32> = target.layers[i].theta.clone().into_data().to_vec().unwrap();
        let err = expected
            .iter()
            .zip(&got)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 1e-4, "layer {i}: max difference {err}");
        let theta0: Vec<f32> = v0.layers[i].theta.clone().into_data().to_vec().unwrap();
        let theta1: Vec<f32> = adapted.value.layers[i]
            .theta
            .clone()
            .into_data()
            .to_vec()
            .unwrap();
        let naive_err = expected
            .iter()
            .zip(theta0.iter().zip(&theta1))
            .map(|(e, (a, b))| (e - ((1.0 - tau as f32) * a + tau as f32 * b)).abs())
            .fold(0.0, f32::max);
        assert!(
            naive_err > 100.0 * err.max(1e-6),
            "layer {i}: the check tells a theta lerp apart ({naive_err} vs {err})"
        );
        let moved = got
            .iter()
            .zip(
                &v0.layers[i]
                    .theta
                    .clone()
                    .into_data()
                    .to_vec::<f32>()
                    .unwrap(),
            )
            .any(|(a, b)| a != b);
        assert!(
            moved,
            "layer {i}: the target moved towards the adapted network"
        );
    }
}

#[test]
fn adapted_plain_model_is_the_adapted_networks() {
    let (model, _) = setup(MacawConfig::default());
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(3, 30, model.config().loss.gamma, 5);
    let batch = buf.gather(&buf.uniform_indices(64, &mut rand::rngs::StdRng::seed_from_u64(2)));
    let adapter = macaw_core::Adapter::new(model.clone());
    let plain = adapter
        .adapt_to_plain_model(&batch, &Default::default())
        .unwrap();
    assert_eq!(plain.config().net.layer_kind, macaw_core::LayerKind::Plain);
    assert!(plain.layout.head.is_none());
    // The plain model's policy acts like the adapted policy.
    let mut adapted = adapter.adapt(&batch).unwrap();
    let mut from_plain = Actor::meta(&plain);
    for obs in [[0.1f32, -0.3, 0.5, 0.2], [1.0, 1.0, -1.0, 0.0]] {
        let (a, b) = (
            adapted.act(&obs[..OBS_DIM]).unwrap(),
            from_plain.act(&obs[..OBS_DIM]).unwrap(),
        );
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
    // And its value function is the adapted one.
    let tb = TaskBatch::<Cpu>::from_host(&[batch], &Default::default()).unwrap();
    let full = adapt(
        &model.layout,
        model.config(),
        &model.params,
        &InitialStates::new(&model.layout, &model.params),
        &tb,
        AdaptOptions::default(),
    );
    let v_adapted = nets::value(&model.layout, &full.value.thetas(), tb.obs.clone());
    let plain_value = macaw_core::nets::MlpState::initial(&plain.layout.value, &plain.params);
    let v_plain = nets::value(&plain.layout, &plain_value.thetas(), tb.obs.clone());
    let diff = scalar((v_adapted - v_plain).abs().max());
    assert!(diff < 1e-4, "value differs by {diff}");
}

#[test]
fn tensor_adapter_acts_like_the_fast_adapter() {
    // burn's adaptation (what the GPU runs) and the host engine give the same policy, also with
    // observation normalisation and two inner steps.
    let mut config = MacawConfig::default();
    config.inner.steps = 2;
    let (mut model, _) = setup(config);
    model.info.obs_mean = Some(vec![0.2; OBS_DIM]);
    model.info.obs_std = Some(vec![1.5; OBS_DIM]);
    let family = PointGoal::default();
    let buf = family.behaviour_buffer(4, 30, model.config().loss.gamma, 5);
    let batch = buf.gather(&buf.uniform_indices(128, &mut rand::rngs::StdRng::seed_from_u64(3)));
    let fast = macaw_core::Adapter::new(model.clone());
    let tensor = macaw_core::TensorAdapter::new(model, &Default::default());
    let mut a = fast.adapt(&batch).unwrap();
    let mut b = futures_lite::future::block_on(tensor.adapt(&batch)).unwrap();
    let mut meta = fast.meta_actor();
    let mut moved = 0.0f32;
    for obs in [
        [0.1f32, -0.3, 0.5, 0.2],
        [1.0, 1.0, -1.0, 0.0],
        [-2.0, 0.4, 0.0, 3.0],
    ] {
        let (x, y, m) = (
            a.act(&obs[..OBS_DIM]).unwrap(),
            b.act(&obs[..OBS_DIM]).unwrap(),
            meta.act(&obs[..OBS_DIM]).unwrap(),
        );
        for ((x, y), m) in x.iter().zip(&y).zip(&m) {
            assert!((x - y).abs() < 1e-5, "fast {x} vs tensor {y}");
            moved = moved.max((x - m).abs());
        }
    }
    assert!(moved > 1e-4, "adaptation did not change the actions");
    // A batch of the wrong size is an error, not a panic.
    let mut wrong = batch.clone();
    wrong.obs_dim += 1;
    let err = futures_lite::future::block_on(tensor.adapt(&wrong)).unwrap_err();
    assert!(
        err.to_string().contains("observation/action sizes"),
        "{err}"
    );
}
