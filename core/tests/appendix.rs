//! Appendix A (Theorems 1 and 2) and appendix B (rank of the weight update).

mod common;

use burn::tensor::{Tensor, TensorData};
use macaw_core::config::{LayerKind, LossConfig};
use macaw_core::layers::{split_theta, LayerState};
use macaw_core::losses;
use macaw_core::model::layout_for;
use macaw_core::nets;
use macaw_core::{Cpu, MacawConfig, Params};

fn t3(v: Vec<f32>, shape: [usize; 3]) -> Tensor<Cpu, 3> {
    Tensor::from_data(TensorData::new(v, shape), &Default::default())
}

fn host(t: Tensor<Cpu, 3>) -> Vec<f64> {
    t.into_data().iter::<f64>().collect()
}

/// Theorem 1: two label sets give the same AWR gradient at a zero policy output. The
/// appendix writes A_2 = log(10) T but computes its gradient with weight 10e, i.e. with
/// A_2 = (1 + log 10) T; that is the pair used here.
#[test]
fn awr_gradient_does_not_identify_labels() {
    let cfg = LossConfig::default();
    let k = 6;
    let t = cfg.awr_temperature as f32;
    let mean = t3(vec![0.0; k], [1, 1, k]);
    let g = |a: f32, adv: f32| {
        let w = t3(vec![(adv / t).exp()], [1, 1, 1]);
        host(losses::awr_grad(
            mean.clone(),
            t3(vec![a; k], [1, 1, k]),
            w,
            &cfg,
        ))
    };
    let (g1, g2) = (g(1.0, t), g(0.1, (1.0 + 10f32.ln()) * t));
    for (a, b) in g1.iter().zip(&g2) {
        assert!((a - b).abs() < 1e-5, "{g1:?} vs {g2:?}");
    }
    assert!(g1[0].abs() > 1.0, "the gradient is not trivially zero");
}

/// Theorem 2: with advantage regression, the action and the advantage are recovered from the
/// gradient.
#[test]
fn macaw_gradient_identifies_labels() {
    let cfg = LossConfig::default();
    let (k, lambda, t) = (6usize, 0.3f64, cfg.awr_temperature);
    let sigma2 = cfg.policy_std * cfg.policy_std;
    let mean_v = vec![0.1f32, -0.2, 0.3, 0.0, 0.5, -0.4];
    let head_pred = 0.7f32;
    let coef = Tensor::<Cpu, 2>::from_data(
        TensorData::new(vec![lambda as f32], [1, 1]),
        &Default::default(),
    );
    for (a, adv) in [(1.0f32, t as f32), (0.1, (1.0 + 10f32.ln()) * t as f32)] {
        let act = t3(vec![a; k], [1, 1, k]);
        let adv_t = t3(vec![adv], [1, 1, 1]);
        let w = ((adv as f64) / t).exp();
        let g_awr = host(losses::awr_grad(
            t3(mean_v.clone(), [1, 1, k]),
            act,
            t3(vec![w as f32], [1, 1, 1]),
            &cfg,
        ));
        let g_adv = host(losses::adv_regression_grad(
            t3(vec![head_pred], [1, 1, 1]),
            adv_t,
            coef.clone(),
        ))[0];
        let adv_rec = (g_adv - 2.0 * lambda * head_pred as f64) / (-2.0 * lambda);
        assert!(
            (adv_rec - adv as f64).abs() < 1e-4,
            "advantage {adv} recovered as {adv_rec}"
        );
        let w_rec = (adv_rec / t).exp();
        for (g, m) in g_awr.iter().zip(&mean_v) {
            let a_rec = (g - w_rec / sigma2 * *m as f64) / (-w_rec / sigma2);
            assert!(
                (a_rec - a as f64).abs() < 1e-3,
                "action {a} recovered as {a_rec}"
            );
        }
    }
}

/// Numerical rank of a row-major matrix (Gram-Schmidt with a relative tolerance).
fn rank(m: &[f64], rows: usize, cols: usize) -> usize {
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let max = (0..rows)
        .map(|r| {
            m[r * cols..(r + 1) * cols]
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    for r in 0..rows {
        let mut v = m[r * cols..(r + 1) * cols].to_vec();
        for b in &basis {
            let d: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
            v.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
        }
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 1e-4 * max {
            basis.push(v.into_iter().map(|x| x / n).collect());
        }
    }
    basis.len()
}

fn weight_update_rank(kind: LayerKind) -> usize {
    let mut c = MacawConfig::default();
    c.net.layer_kind = kind;
    c.net.hidden = vec![8];
    c.net.advantage_head = false;
    c.net.latent_dim = 10;
    let layout = layout_for(&c, 5, 3);
    let params = Params::<Cpu>::init(&layout, 3, &Default::default());
    let spec = &layout.value.layers[0];
    let state = nets::MlpState::<Cpu>::initial(&layout.value, &params);
    let x = t3(vec![0.3, -0.5, 0.8, 0.1, -0.9], [1, 1, 5]);
    let trace = nets::forward(&layout.value, &state.thetas(), x);
    let target = t3(vec![1.0], [1, 1, 1]);
    let d = losses::mse_grad(trace.output(), target);
    let (grads, _) = nets::backward(&layout.value, &state.thetas(), &trace, d, None);
    let before: &LayerState<Cpu> = &state.layers[0];
    let after = before.step(spec, &params, grads[0].clone(), false);
    let (w0, _) = split_theta(&before.theta, spec);
    let (w1, _) = split_theta(&after.theta, spec);
    rank(&host(w1 - w0), spec.d_in, spec.d_out)
}

#[test]
fn weight_transform_step_changes_weights_by_more_than_rank_one() {
    assert!(weight_update_rank(LayerKind::WeightTransform) > 1);
}

#[test]
fn plain_step_changes_weights_by_rank_one() {
    assert_eq!(weight_update_rank(LayerKind::Plain), 1);
}
