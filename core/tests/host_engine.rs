//! The host engine ([`macaw_core::host`]) computes the same mathematics as the burn reference:
//! the same losses, adapted parameters and meta-gradients (f32 tolerance) on random networks
//! and batches, for one and two inner steps, weight-transform and plain layers, with and
//! without the advantage head, second and first order; and the two engines' conformance files
//! agree.

mod common;

use common::{assert_same_losses, host_batch, random_batch, rel, small_config};
use macaw_core::adapt::{adapt, AdaptOptions, InitialStates};
use macaw_core::config::{LayerKind, MetaGradient, PolicyLoss};
use macaw_core::host::{self, HostModel, HostTasks};
use macaw_core::meta::{meta_gradient, Engine};
use macaw_core::model::layout_for;
use macaw_core::tensor_file::TensorFile;
use macaw_core::{conformance, model_file};
use macaw_core::{Cpu, MacawConfig, MacawModel, MetaLearner, Params};

const OBS: usize = 4;
const ACT: usize = 3;

fn configs() -> Vec<(&'static str, MacawConfig)> {
    let base = small_config();
    let mut two = base.clone();
    two.inner.steps = 2;
    let mut plain = base.clone();
    plain.net.layer_kind = LayerKind::Plain;
    let mut fo = base.clone();
    fo.outer.meta_gradient = MetaGradient::FirstOrder;
    let mut fo_two = fo.clone();
    fo_two.inner.steps = 2;
    let mut bc = base.clone();
    bc.loss.policy_loss = PolicyLoss::MaximumLikelihood;
    bc.net.advantage_head = false;
    let mut three_plain = plain.clone();
    three_plain.inner.steps = 3;
    vec![
        ("weight transform, 1 step", base),
        ("weight transform, 2 steps", two),
        ("plain, 1 step", plain),
        ("plain, 3 steps", three_plain),
        ("first order", fo),
        ("first order, 2 steps", fo_two),
        ("maximum likelihood, no head", bc),
    ]
}

/// The host engine's meta-gradient of a task minibatch given as tensors.
fn fast_meta_gradient(
    layout: &macaw_core::ModelLayout,
    config: &MacawConfig,
    host: &[Vec<f32>],
    inner: &macaw_core::TaskBatch<Cpu>,
    outer: &macaw_core::TaskBatch<Cpu>,
) -> host::FastMetaGradient<Vec<f32>> {
    let (inner, outer) = (
        HostTasks::from_task_batch(inner),
        HostTasks::from_task_batch(outer),
    );
    host::meta_gradient(layout, config, host, &inner, &outer)
}

#[test]
fn meta_gradient_equals_reference() {
    for (name, config) in configs() {
        let layout = layout_for(&config, OBS, ACT);
        let params = Params::<Cpu>::init(&layout, 11, &Default::default());
        let inner = random_batch(3, 3, 17, OBS, ACT);
        let outer = random_batch(4, 3, 13, OBS, ACT);
        let (total, terms, grads) = meta_gradient(&layout, &config, &params, &inner, &outer);
        let fast = fast_meta_gradient(&layout, &config, &params.to_host(), &inner, &outer);
        let rt = (fast.objective - total).abs() / total.abs().max(1e-6);
        assert!(rt < 1e-5, "{name}: objective {} vs {total}", fast.objective);
        let t32 = |t: burn::tensor::Tensor<Cpu, 1>| t.into_data().to_vec::<f32>().unwrap();
        let f32s = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<_>>();
        for (label, a, b) in [
            ("value_inner", &fast.value_inner, terms.value_inner),
            ("policy_inner", &fast.policy_inner, terms.policy_inner),
            ("value_outer", &fast.value_outer, terms.value_outer),
            ("policy_outer", &fast.policy_outer, terms.policy_outer),
        ] {
            let r = rel(&f32s(a), &t32(b));
            assert!(r < 1e-5, "{name}: {label} differs by {r:e}");
        }
        let reference = grads.into_host();
        for (spec, (a, b)) in layout.tensors.iter().zip(fast.grads.iter().zip(&reference)) {
            let r = rel(a, b);
            assert!(
                r < 2e-4,
                "{name}: gradient of {} differs by {r:e} (scale {})",
                spec.name,
                b.iter().fold(0f32, |m, v| m.max(v.abs()))
            );
        }
        // Every tensor that the reference gives a gradient gets one from the host engine too.
        let nonzero = |g: &[f32]| g.iter().any(|v| *v != 0.0);
        for (spec, (a, b)) in layout.tensors.iter().zip(fast.grads.iter().zip(&reference)) {
            assert_eq!(nonzero(a), nonzero(b), "{name}: {} zero pattern", spec.name);
        }
    }
}

#[test]
fn adaptation_equals_reference() {
    // With a first-order meta-gradient the host engine writes W z' in its first-order form:
    // the same adapted parameters.
    for (name, config) in configs() {
        let layout = layout_for(&config, OBS, ACT);
        let params = Params::<Cpu>::init(&layout, 5, &Default::default());
        let batch = random_batch(9, 1, 31, OBS, ACT);
        let reference = adapt(
            &layout,
            &config,
            &params,
            &InitialStates::new(&layout, &params),
            &batch,
            AdaptOptions::default(),
        );
        let model = HostModel::new(layout.clone(), config.clone(), params.to_host());
        let fast = model.adapt(&host_batch(&batch)).unwrap();
        let host = |ts: Vec<burn::tensor::Tensor<Cpu, 2>>| -> Vec<Vec<f32>> {
            ts.into_iter()
                .map(|t| t.into_data().to_vec::<f32>().unwrap())
                .collect()
        };
        let ref_value = host(reference.value.thetas());
        let ref_policy = host(reference.policy.body.thetas());
        // Both forms of the policy's inner gradient (wasm computes it after the advantages).
        let first = model
            .clone()
            .with_advantages_first(true)
            .adapt(&host_batch(&batch))
            .unwrap();
        for (form, adapted) in [("by rows", &fast), ("advantages first", &first)] {
            for (i, (a, b)) in adapted.value.iter().zip(&ref_value).enumerate() {
                let r = rel(a, b);
                assert!(
                    r < 1e-5,
                    "{name}, {form}: adapted value layer {i} differs by {r:e}"
                );
            }
            for (i, (a, b)) in adapted.policy.iter().zip(&ref_policy).enumerate() {
                let r = rel(a, b);
                assert!(
                    r < 1e-5,
                    "{name}, {form}: adapted policy layer {i} differs by {r:e}"
                );
            }
        }
        // Adaptation moved the policy (the comparison is not between two unadapted copies).
        let meta = model.meta_policy();
        assert!(
            rel(&fast.policy[0], &meta[0]) > 1e-6,
            "{name}: policy did not move"
        );
    }
}

/// The largest gaps between two conformance outputs, each relative to the tensor's largest
/// magnitude in `reference` ([`rel`]), among the gradients, the adapted tensors and the losses
/// (with the objective): `(kind, gap, tensor)`; after checking that both hold the same
/// tensors with the same shapes.
fn conformance_gaps(fast: &[u8], reference: &[u8], what: &str) -> Vec<(&'static str, f64, String)> {
    let (a, b) = (
        TensorFile::from_bytes(fast).unwrap(),
        TensorFile::from_bytes(reference).unwrap(),
    );
    let names = |f: &TensorFile| f.tensors.keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&a), names(&b), "{what}: tensor names");
    let mut worst: Vec<_> = ["grad", "adapted", "loss"]
        .into_iter()
        .map(|k| (k, 0.0, String::new()))
        .collect();
    for (name, t) in &b.tensors {
        let h = &a.tensors[name];
        assert_eq!(h.shape, t.shape, "{what}: shape of {name}");
        assert!(h.data.iter().all(|v| v.is_finite()), "{what}: {name}");
        let r = rel(&h.data, &t.data);
        let kind = name.split('.').next().unwrap();
        let w = worst
            .iter_mut()
            .find(|w| w.0 == kind || (w.0 == "loss" && kind == "objective"))
            .unwrap_or_else(|| panic!("{what}: unexpected tensor {name}"));
        if r >= w.1 {
            (w.1, w.2) = (r, name.clone());
        }
    }
    worst
}

/// `conformance::run_host` writes the file `conformance::run` (the tensor engine) writes: the
/// same tensors and shapes, the same values to f32 rounding, for every configuration above
/// (both layer kinds, one to three inner steps, first order, no head) and at the standard
/// sizes, where the host engine's own kernels run.
#[test]
fn conformance_files_of_both_engines_agree() {
    let device = Default::default();
    let mut cases: Vec<_> = configs()
        .into_iter()
        .map(|(name, c)| (name, c, OBS, ACT, 3, 7))
        .collect();
    cases.push(("standard sizes", MacawConfig::default(), 20, 6, 5, 256));
    for (name, config, obs, act, tasks, n) in cases {
        let model = MacawModel::<Cpu>::init("test-env", obs, act, config, 7, &device).unwrap();
        let model = model_file::to_bytes(&model);
        let inner = random_batch(51, tasks, n, obs, act);
        let outer = random_batch(52, tasks, n + 2, obs, act);
        let batch = conformance::batch_file(&inner, &outer).to_bytes();
        let fast = conformance::run_host(&model, &batch).unwrap();
        let reference = conformance::run::<Cpu>(&model, &batch, &device).unwrap();
        for (kind, gap, tensor) in conformance_gaps(&fast, &reference, name) {
            println!("{name}: largest {kind} gap {gap:.2e} ({tensor})");
            assert!(gap < 1e-4, "{name}: {tensor} differs by {gap:e}");
        }
    }
    // The host engine reads the batch file as the tensor engine does.
    let model = MacawModel::<Cpu>::init("test-env", OBS, ACT, small_config(), 7, &device);
    let model = model_file::to_bytes(&model.unwrap());
    let inner = random_batch(51, 2, 5, OBS, ACT);
    let mut bad = conformance::batch_file(&inner, &inner);
    bad.tensors.remove("outer.obs");
    let err = conformance::run_host(&model, &bad.to_bytes()).unwrap_err();
    assert!(err.to_string().contains("outer.obs"), "{err}");
}

#[test]
fn learners_of_both_engines_take_the_same_steps() {
    let config = small_config();
    let layout = layout_for(&config, OBS, ACT);
    let params = Params::<Cpu>::init(&layout, 2, &Default::default());
    let mk = |e| {
        MetaLearner::new(layout.clone(), config.clone(), params.clone())
            .unwrap()
            .with_engine(e)
    };
    let (mut fast, mut reference) = (mk(Engine::Host), mk(Engine::Tensor));
    for step in 0..3 {
        let inner = random_batch(20 + step, 3, 16, OBS, ACT);
        let outer = random_batch(40 + step, 3, 16, OBS, ACT);
        let a = fast.step(&inner, &outer).unwrap();
        let b = reference.step(&inner, &outer).unwrap();
        assert_same_losses(&a, &b, 1e-4, &format!("step {step}"));
    }
    for (spec, (a, b)) in layout
        .tensors
        .iter()
        .zip(fast.host_params().iter().zip(reference.host_params()))
    {
        let r = rel(a, b);
        assert!(r < 1e-4, "{} after 3 steps differs by {r:e}", spec.name);
    }
}

#[test]
fn non_finite_gradients_stop_the_step_and_leave_parameters_untouched() {
    let config = small_config();
    let layout = layout_for(&config, OBS, ACT);
    let mut host = Params::<Cpu>::init(&layout, 2, &Default::default()).to_host();
    let i = layout.index_of("policy.body.0.b").unwrap();
    host[i][0] = f32::INFINITY;
    let params = Params::<Cpu>::from_host(&layout, &host, &Default::default());
    for engine in [Engine::Host, Engine::Tensor] {
        let mut learner = MetaLearner::new(layout.clone(), config.clone(), params.clone())
            .unwrap()
            .with_engine(engine);
        let inner = random_batch(1, 3, 16, OBS, ACT);
        let outer = random_batch(2, 3, 16, OBS, ACT);
        let err = learner.step(&inner, &outer).unwrap_err();
        assert!(
            err.to_string().contains("not finite"),
            "{engine:?}: unexpected error {err}"
        );
        assert_eq!(
            learner.host_params(),
            host.as_slice(),
            "{engine:?}: parameters changed"
        );
        assert_eq!(
            learner.optimizer.step, 0,
            "{engine:?}: the optimiser stepped"
        );
    }
}

/// At Cheetah sizes (standard configuration, 5 tasks of 256 transitions) the host engine's own
/// kernels are the ones that run: the AVX2 weight-transform products and the products split
/// over the cores. The same comparisons as above hold there.
#[test]
fn standard_sizes_equal_reference() {
    let config = MacawConfig::default();
    let (obs, act) = (20, 6);
    let layout = layout_for(&config, obs, act);
    let params = Params::<Cpu>::init(&layout, 3, &Default::default());
    let inner = random_batch(21, 5, 256, obs, act);
    let outer = random_batch(22, 5, 256, obs, act);
    let (total, _, grads) = meta_gradient(&layout, &config, &params, &inner, &outer);
    let host = params.to_host();
    let fast = fast_meta_gradient(&layout, &config, &host, &inner, &outer);
    let rt = (fast.objective - total).abs() / total.abs().max(1e-6);
    assert!(rt < 1e-4, "objective {} vs {total}", fast.objective);
    for (spec, (a, b)) in layout
        .tensors
        .iter()
        .zip(fast.grads.iter().zip(&grads.into_host()))
    {
        let r = rel(a, b);
        assert!(r < 1e-3, "gradient of {} differs by {r:e}", spec.name);
    }
    // The same task minibatch gives bit-identical gradients again: where the parts of a
    // product ran does not change the result.
    let again = fast_meta_gradient(&layout, &config, &host, &inner, &outer);
    assert_eq!(again.grads, fast.grads);

    let batch = random_batch(23, 1, 256, obs, act);
    let reference = adapt(
        &layout,
        &config,
        &params,
        &InitialStates::new(&layout, &params),
        &batch,
        AdaptOptions::default(),
    );
    let model = HostModel::new(layout.clone(), config.clone(), host);
    let adapted = model.adapt(&host_batch(&batch)).unwrap();
    let first = model
        .with_advantages_first(true)
        .adapt(&host_batch(&batch))
        .unwrap();
    let thetas = reference.policy.body.thetas();
    for (i, (a, t)) in adapted.policy.iter().zip(thetas).enumerate() {
        let b = t.into_data().to_vec::<f32>().unwrap();
        let r = rel(a, &b);
        assert!(r < 1e-4, "adapted policy layer {i} differs by {r:e}");
        let r = rel(&first.policy[i], &b);
        assert!(
            r < 1e-4,
            "advantages first: adapted policy layer {i} differs by {r:e}"
        );
    }
}

/// The parts of adaptation computed outside the tape (`host::direct`: a layer's first step,
/// the advantages) give exactly the values of the tape operations they replace.
#[test]
fn parts_outside_the_tape_equal_the_tape_exactly() {
    for (name, config) in configs() {
        let layout = layout_for(&config, OBS, ACT);
        let params = Params::<Cpu>::init(&layout, 7, &Default::default()).to_host();
        let batch = host_batch(&random_batch(5, 1, 64, OBS, ACT));
        let tasks = HostTasks::from_batches(std::slice::from_ref(&batch)).unwrap();
        let mut g = host::graph::Graph::new(&layout, &config, &params, false);
        let b = g.batch(&tasks);
        let spec = &layout.value;
        let start = g.initial_mlp(spec, None);
        let grads: Vec<_> = start
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let p = g.tape.shape(l.theta)[2];
                let v = (0..p).map(|k| ((k * 7 + i) as f32 * 0.37).sin()).collect();
                g.tape.constant([1, 1, p], v)
            })
            .collect();
        let stepped = g.step_mlp(spec, &start, &grads);
        let mut on_tape = Vec::new();
        for (i, ((s, l), &gr)) in spec
            .layers
            .iter()
            .zip(&start.layers)
            .zip(&grads)
            .enumerate()
        {
            let theta = g.step_layer(s, l, gr).theta;
            on_tape.push(g.tape.value(theta).to_vec());
            assert_eq!(
                g.tape.value(stepped.layers[i].theta),
                on_tape[i],
                "{name}: stepped layer {i}"
            );
        }
        // With W^wt by blocks of columns the step sums in another order: the same values up
        // to rounding.
        let blocks = host::column_blocks::of_model(&layout, &params);
        let mut gb =
            host::graph::Graph::new(&layout, &config, &params, false).with_column_blocks(&blocks);
        let start_b = gb.initial_mlp(spec, None);
        let grads_b: Vec<_> = grads
            .iter()
            .map(|&v| gb.tape.constant(g.tape.shape(v), g.tape.value(v).to_vec()))
            .collect();
        let stepped_b = gb.step_mlp(spec, &start_b, &grads_b);
        for (i, l) in stepped_b.layers.iter().enumerate() {
            let r = rel(gb.tape.value(l.theta), &on_tape[i]);
            assert!(
                r < 1e-6,
                "{name}: layer {i} stepped by column blocks differs by {r:e}"
            );
        }
        let thetas = g.thetas(&stepped, false);
        let adv = g.advantages(&thetas, &b);
        let r = g.bootstrapped_return(&thetas, &b);
        let v = g.value(&thetas, b.obs);
        let on_tape = g.tape.sub(r, v);
        assert_eq!(
            g.tape.value(adv),
            g.tape.value(on_tape),
            "{name}: advantages"
        );
    }
}
