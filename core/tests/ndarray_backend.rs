//! The tensor engine on burn-ndarray (`--features ndarray`) computes what it computes on
//! flex, the default CPU backend: the same adapted parameters and the same meta-gradient
//! to f32 tolerance, for weight-transform and plain layers, second and first order. Run by
//! `scripts/test.sh` as `cargo test -p macaw-core --features ndarray --test ndarray_backend`.
#![cfg(feature = "ndarray")]

mod common;

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;
use common::{random_batch, rel, small_config};
use macaw_core::adapt::{adapt, AdaptOptions, InitialStates};
use macaw_core::config::{LayerKind, MetaGradient};
use macaw_core::host::HostModel;
use macaw_core::meta::meta_gradient;
use macaw_core::model::layout_for;
use macaw_core::{Cpu, MacawConfig, Params, TaskBatch};

type Nd = burn_ndarray::NdArray<f32>;

const OBS: usize = 4;
const ACT: usize = 3;

fn configs() -> Vec<(&'static str, MacawConfig)> {
    let base = small_config();
    let mut plain = base.clone();
    plain.net.layer_kind = LayerKind::Plain;
    let mut fo = base.clone();
    fo.outer.meta_gradient = MetaGradient::FirstOrder;
    let mut two = base.clone();
    two.inner.steps = 2;
    vec![
        ("weight transform", base),
        ("plain", plain),
        ("first order", fo),
        ("weight transform, 2 steps", two),
    ]
}

fn moved<const D: usize, B: Backend>(t: &Tensor<Cpu, D>) -> Tensor<B, D> {
    Tensor::from_data(t.to_data(), &Default::default())
}

fn on_nd(b: &TaskBatch<Cpu>) -> TaskBatch<Nd> {
    TaskBatch {
        obs: moved(&b.obs),
        actions: moved(&b.actions),
        mc_return: moved(&b.mc_return),
        terminal_obs: moved(&b.terminal_obs),
        terminal_discount: moved(&b.terminal_discount),
    }
}

fn host<B: Backend, const D: usize>(ts: Vec<Tensor<B, D>>) -> Vec<Vec<f32>> {
    ts.into_iter()
        .map(|t| t.into_data().convert::<f32>().to_vec::<f32>().unwrap())
        .collect()
}

#[test]
fn adaptation_is_the_same_on_ndarray_and_flex() {
    for (name, config) in configs() {
        let layout = layout_for(&config, OBS, ACT);
        let flex = Params::<Cpu>::init(&layout, 5, &Default::default());
        let nd = Params::<Nd>::from_host(&layout, &flex.to_host(), &Default::default());
        let batch = random_batch(9, 1, 31, OBS, ACT);
        let a = adapt(
            &layout,
            &config,
            &flex,
            &InitialStates::new(&layout, &flex),
            &batch,
            AdaptOptions::default(),
        );
        let b = adapt(
            &layout,
            &config,
            &nd,
            &InitialStates::new(&layout, &nd),
            &on_nd(&batch),
            AdaptOptions::default(),
        );
        let pairs = [
            ("value", host(a.value.thetas()), host(b.value.thetas())),
            (
                "policy",
                host(a.policy.body.thetas()),
                host(b.policy.body.thetas()),
            ),
        ];
        for (what, fa, na) in pairs {
            for (i, (x, y)) in fa.iter().zip(&na).enumerate() {
                let r = rel(y, x);
                assert!(
                    r < 1e-5,
                    "{name}: adapted {what} layer {i} differs by {r:e}"
                );
            }
        }
        let meta = HostModel::new(layout.clone(), config.clone(), flex.to_host()).meta_policy();
        let adapted = host(a.policy.body.thetas());
        assert!(
            rel(&adapted[0], &meta[0]) > 1e-6,
            "{name}: adaptation moved the policy"
        );
    }
}

#[test]
fn meta_gradient_is_the_same_on_ndarray_and_flex() {
    for (name, config) in configs() {
        let layout = layout_for(&config, OBS, ACT);
        let flex = Params::<Cpu>::init(&layout, 11, &Default::default());
        let nd = Params::<Nd>::from_host(&layout, &flex.to_host(), &Default::default());
        let inner = random_batch(3, 3, 17, OBS, ACT);
        let outer = random_batch(4, 3, 13, OBS, ACT);
        let (ft, _, fg) = meta_gradient(&layout, &config, &flex, &inner, &outer);
        let (nt, _, ng) = meta_gradient(&layout, &config, &nd, &on_nd(&inner), &on_nd(&outer));
        assert!(
            (ft - nt).abs() <= 1e-5 * ft.abs().max(1e-6),
            "{name}: objective {nt} on ndarray vs {ft} on flex"
        );
        let (fg, ng) = (fg.to_host(), ng.to_host());
        assert_eq!(fg.len(), ng.len());
        let mut nonzero = false;
        for (i, (x, y)) in fg.iter().zip(&ng).enumerate() {
            let r = rel(y, x);
            assert!(
                r < 1e-4,
                "{name}: meta-gradient tensor {i} differs by {r:e}"
            );
            nonzero |= x.iter().any(|v| *v != 0.0);
        }
        assert!(nonzero, "{name}: the meta-gradient is not all zero");
    }
}
