//! Helpers shared by the integration tests.
#![allow(dead_code)]

use burn::tensor::{Tensor, TensorData};
use macaw_core::batch::TaskBatch;
use macaw_core::host::HostTasks;
use macaw_core::layout::{Group, ModelLayout};
use macaw_core::{Cpu, MacawConfig, Params};
use macaw_core::{HostBatch, MetaReport};
use rand::{Rng, SeedableRng};

/// Makes every tensor of this test binary f64 (call first in each test of an f64 binary).
pub fn use_f64() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        burn::tensor::backend::set_default_dtypes::<Cpu>(
            &Default::default(),
            burn::tensor::DType::F64,
            burn::tensor::DType::I64,
        )
        .expect("set f64 before any tensor exists");
    });
}

/// A small configuration whose second-order terms are large enough to see.
pub fn small_config() -> MacawConfig {
    let mut c = MacawConfig::default();
    c.net.hidden = vec![6, 5];
    c.net.head_hidden = vec![4];
    c.net.latent_dim = 3;
    c.net.wt_init_range = 0.5;
    c.inner.step_size_init = 0.05;
    c.loss.adv_coef_init = 0.5;
    c
}

fn random3(rng: &mut impl Rng, shape: [usize; 3], lo: f32, hi: f32) -> Tensor<Cpu, 3> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(lo..hi)).collect();
    Tensor::from_data(TensorData::new(v, shape), &Default::default())
}

/// A random task batch `[t, n, ...]`.
pub fn random_batch(seed: u64, t: usize, n: usize, obs: usize, act: usize) -> TaskBatch<Cpu> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    TaskBatch {
        obs: random3(&mut rng, [t, n, obs], -1.0, 1.0),
        actions: random3(&mut rng, [t, n, act], -0.9, 0.9),
        mc_return: random3(&mut rng, [t, n, 1], -2.0, 2.0),
        terminal_obs: random3(&mut rng, [t, n, obs], -1.0, 1.0),
        terminal_discount: random3(&mut rng, [t, n, 1], 0.5, 1.0),
    }
}

/// A random direction that is non-zero only on the tensors of `group` (and, if given, only on
/// tensors whose name contains `filter`).
pub fn direction(
    layout: &ModelLayout,
    seed: u64,
    group: Group,
    filter: Option<&str>,
) -> Params<Cpu> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let tensors = layout
        .tensors
        .iter()
        .map(|spec| {
            let on = spec.group == group && filter.is_none_or(|f| spec.name.contains(f));
            let v: Vec<f32> = (0..spec.numel())
                .map(|_| if on { rng.random_range(-1.0..1.0) } else { 0.0 })
                .collect();
            Tensor::from_data(TensorData::new(v, spec.shape), &Default::default())
        })
        .collect();
    Params { tensors }
}

/// Max |a - b| over max |b| (at least 1e-6): a relative error against the tensor's scale.
pub fn rel(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6) as f64;
    let diff = a
        .iter()
        .zip(b)
        .fold(0f64, |m, (x, y)| m.max((*x as f64 - *y as f64).abs()));
    diff / scale
}

/// The one task of a `[1, n, ...]` batch as a host batch.
pub fn host_batch(b: &TaskBatch<Cpu>) -> HostBatch {
    let h = HostTasks::from_task_batch(b);
    HostBatch {
        obs_dim: h.obs_dim,
        act_dim: h.act_dim,
        len: h.len,
        obs: h.obs,
        actions: h.actions,
        mc_return: h.mc_return,
        terminal_obs: h.terminal_obs,
        terminal_discount: h.terminal_discount,
    }
}

/// Asserts that two meta-steps report the same four losses, to `tol` relative (absolute
/// below 1).
pub fn assert_same_losses(a: &MetaReport, b: &MetaReport, tol: f64, what: &str) {
    for (x, y) in [
        (a.value_inner, b.value_inner),
        (a.policy_inner, b.policy_inner),
        (a.value_outer, b.value_outer),
        (a.policy_outer, b.policy_outer),
    ] {
        assert!(
            (x - y).abs() <= tol * y.abs().max(1.0),
            "{what}: {a:?} vs {b:?}"
        );
    }
}
