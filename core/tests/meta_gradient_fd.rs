//! The meta-gradient equals central finite differences of the meta-objective in f64, for
//! every parameter group, on the burn reference and on the host engine (in f64), and the
//! first-order variant differs from it.

mod common;

use common::{direction, random_batch, small_config, use_f64};
use macaw_core::config::{LayerKind, MetaGradient};
use macaw_core::host::HostTasks;
use macaw_core::layout::Group;
use macaw_core::meta::{meta_gradient, meta_objective_with};
use macaw_core::model::layout_for;
use macaw_core::{Cpu, MacawConfig, Params};

const OBS: usize = 3;
const ACT: usize = 2;

fn check(config: &MacawConfig, cases: &[(Group, Option<&str>)]) {
    use_f64();
    let layout = layout_for(config, OBS, ACT);
    let params = Params::<Cpu>::init(&layout, 7, &Default::default());
    let inner = random_batch(1, 2, 9, OBS, ACT);
    let outer = random_batch(2, 2, 8, OBS, ACT);
    let (_, _, grads) = meta_gradient(&layout, config, &params, &inner, &outer);
    // The host engine in f64 on the same parameters and batches (f32 values, exact in f64).
    let host64: Vec<Vec<f64>> = params
        .tensors
        .iter()
        .map(|t| t.clone().into_data().convert::<f64>().to_vec().unwrap())
        .collect();
    let fast = macaw_core::host::meta_gradient(
        &layout,
        config,
        &host64,
        &HostTasks::from_task_batch(&inner).convert::<f64>(),
        &HostTasks::from_task_batch(&outer).convert::<f64>(),
    );
    let (_, _, fixed) = meta_objective_with(&layout, config, &params, &inner, &outer, None);
    let objective = |p: &Params<Cpu>| {
        let (total, _, _) = meta_objective_with(&layout, config, p, &inner, &outer, Some(&fixed));
        macaw_core::params::scalar(total)
    };
    for (i, (group, filter)) in cases.iter().enumerate() {
        let d = direction(&layout, 100 + i as u64, *group, *filter);
        let analytic = grads.dot(&d);
        let h = 1e-5;
        let fd = (objective(&params.add_scaled(&d, h)) - objective(&params.add_scaled(&d, -h)))
            / (2.0 * h);
        let rel = (analytic - fd).abs() / fd.abs().max(1e-8);
        let fast_analytic: f64 = fast
            .grads
            .iter()
            .zip(d.to_host())
            .map(|(g, dv)| g.iter().zip(dv).map(|(a, b)| a * b as f64).sum::<f64>())
            .sum();
        let fast_rel = (fast_analytic - fd).abs() / fd.abs().max(1e-8);
        assert!(
            fast_rel < 1e-5,
            "{group:?} {filter:?}: host engine {fast_analytic} vs finite differences {fd} (rel {fast_rel:e})"
        );
        assert!(
            analytic.abs() > 1e-6,
            "{group:?} {filter:?}: gradient along the direction is zero ({analytic})"
        );
        assert!(
            rel < 1e-5,
            "{group:?} {filter:?}: analytic {analytic} vs finite differences {fd} (rel {rel:e})"
        );
    }
}

const CASES: [(Group, Option<&str>); 6] = [
    (Group::Value, None),
    (Group::Policy, Some("body")),
    (Group::Policy, Some("head")),
    (Group::Adaptation, Some("value")),
    (Group::Adaptation, Some("policy")),
    (Group::Adaptation, Some("adv_coef")),
];

#[test]
fn second_order_meta_gradient_matches_finite_differences() {
    check(&small_config(), &CASES);
}

#[test]
fn second_order_meta_gradient_matches_finite_differences_with_two_inner_steps() {
    let mut config = small_config();
    config.inner.steps = 2;
    check(&config, &CASES);
}

#[test]
fn plain_layers_meta_gradient_matches_finite_differences() {
    let mut config = small_config();
    config.net.layer_kind = LayerKind::Plain;
    check(&config, &CASES);
}

#[test]
fn first_order_variant_differs_and_ignores_head() {
    use_f64();
    let config = small_config();
    let mut fo = config.clone();
    fo.outer.meta_gradient = MetaGradient::FirstOrder;
    let layout = layout_for(&config, OBS, ACT);
    let params = Params::<Cpu>::init(&layout, 7, &Default::default());
    let inner = random_batch(1, 2, 9, OBS, ACT);
    let outer = random_batch(2, 2, 8, OBS, ACT);
    let (j2, _, g2) = meta_gradient(&layout, &config, &params, &inner, &outer);
    let (j1, _, g1) = meta_gradient(&layout, &fo, &params, &inner, &outer);
    assert!(
        (j1 - j2).abs() < 1e-9 * j2.abs().max(1.0),
        "same objective value"
    );
    let norm = |p: &Params<Cpu>, names: &dyn Fn(&str) -> bool| {
        layout
            .tensors
            .iter()
            .zip(&p.tensors)
            .filter(|(s, _)| names(&s.name))
            .map(|(_, t)| macaw_core::params::scalar(t.clone().powi_scalar(2).sum()))
            .sum::<f64>()
            .sqrt()
    };
    let head = |n: &str| n.starts_with("policy.head") && !n.ends_with(".step") || n == "adv_coef";
    assert_eq!(
        norm(&g1, &head),
        0.0,
        "first order: no gradient reaches the advantage head and c"
    );
    assert!(
        norm(&g2, &head) > 1e-6,
        "second order: the advantage head and c get a gradient"
    );
    let diff = g1.add_scaled(&g2, -1.0);
    let all = |_: &str| true;
    let rel = norm(&diff, &all) / norm(&g2, &all);
    assert!(
        rel > 1e-2,
        "first- and second-order meta-gradients differ visibly (relative {rel})"
    );
}

#[test]
fn few_shot_meta_gradient_matches_finite_differences() {
    use macaw_core::fewshot::{episode_loss, Episodes, FewShotConfig, FewShotModel, GlyphSet};
    use rand::SeedableRng;
    use_f64();
    for model in [FewShotModel::Wt, FewShotModel::Plain] {
        let mut cfg = FewShotConfig::for_model(model);
        cfg.ways = 3;
        cfg.queries = 2;
        cfg.net.hidden = vec![5];
        cfg.net.latent_dim = 3;
        cfg.inner_steps = 2;
        cfg.inner_lr = 0.3;
        let (specs, mlp) = cfg.layout();
        let params = Params::<Cpu>::init_specs(&specs, 1, &Default::default());
        let set = GlyphSet::generated(6, 4, 2);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let ep = Episodes::<Cpu>::sample(&set, &cfg, 2, &mut rng, &Default::default()).unwrap();
        type A = burn::backend::Autodiff<Cpu>;
        let leaves = Params::<A>::leaves(&params);
        let lift =
            |t: &burn::tensor::Tensor<Cpu, 3>| burn::tensor::Tensor::<A, 3>::from_inner(t.clone());
        let ep_a = Episodes {
            support_x: lift(&ep.support_x),
            support_y: lift(&ep.support_y),
            query_x: lift(&ep.query_x),
            query_y: lift(&ep.query_y),
        };
        let (loss, _) = episode_loss(&mlp, &cfg, &leaves, &ep_a);
        let grads = leaves.grads(&loss.backward());
        let objective =
            |p: &Params<Cpu>| macaw_core::params::scalar(episode_loss(&mlp, &cfg, p, &ep).0);
        let layout = macaw_core::layout::ModelLayout {
            tensors: specs.clone(),
            ..layout_for(&small_config(), OBS, ACT)
        };
        for (i, group) in [Group::Policy, Group::Adaptation].into_iter().enumerate() {
            let d = direction(&layout, 50 + i as u64, group, None);
            let analytic = grads.dot(&d);
            let h = 1e-5;
            let fd = (objective(&params.add_scaled(&d, h)) - objective(&params.add_scaled(&d, -h)))
                / (2.0 * h);
            let rel = (analytic - fd).abs() / fd.abs().max(1e-8);
            assert!(
                analytic.abs() > 1e-6 && rel < 1e-5,
                "{model:?} {group:?}: {analytic} vs {fd}"
            );
        }
    }
}
