//! Benchmark of the standard configuration at Cheetah sizes (obs 20, act 6, batches of 256,
//! 5 tasks): second-order meta-step, first-order meta-step, adaptation (one value and one
//! policy step, then materialising the actor), acting on one observation.
//!
//! `cargo run --release -p macaw-core --example bench [-- --json FILE] [--reps N]`
//! With `--features ndarray`, burn-ndarray is measured beside flex.

use std::time::Instant;

use burn::tensor::backend::Backend;
use macaw_core::batch::{sample_meta_batch, MetaBatch, TaskBatch, TaskBuffer};
use macaw_core::config::MetaGradient;
use macaw_core::meta::Engine;
use macaw_core::{Adapter, MacawConfig, MacawModel, MetaLearner};
use rand::SeedableRng;

#[path = "support/random_buffer.rs"]
mod support;
use support::{random_buffer, ACT, OBS};

fn buffers(n_tasks: usize) -> Vec<TaskBuffer> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    (0..n_tasks)
        .map(|_| random_buffer(&mut rng, 5, 200))
        .collect()
}

/// Median, min and max of `reps` timings of `f` in seconds (after one warm-up call).
fn time(reps: usize, mut f: impl FnMut()) -> [f64; 3] {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    [t[t.len() / 2], t[0], t[t.len() - 1]]
}

fn bench<B: Backend>(name: &str, reps: usize) -> serde_json::Value {
    let device = B::Device::default();
    let bufs = buffers(5);
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    let MetaBatch { inner, outer, .. } = sample_meta_batch(&bufs, 5, 256, 256, &mut rng).unwrap();
    let inner = TaskBatch::<B>::from_host(&inner, &device).unwrap();
    let outer = TaskBatch::<B>::from_host(&outer, &device).unwrap();
    let mut out = serde_json::Map::new();
    for (label, mg, engine) in [
        (
            "meta_step_second_order",
            MetaGradient::SecondOrder,
            Engine::Fast,
        ),
        (
            "meta_step_first_order",
            MetaGradient::FirstOrder,
            Engine::Fast,
        ),
        (
            "meta_step_second_order_reference",
            MetaGradient::SecondOrder,
            Engine::Reference,
        ),
        (
            "meta_step_first_order_reference",
            MetaGradient::FirstOrder,
            Engine::Reference,
        ),
    ] {
        let mut config = MacawConfig::default();
        config.outer.meta_gradient = mg;
        let model = MacawModel::<B>::init("bench", OBS, ACT, config.clone(), 0, &device).unwrap();
        let mut learner = MetaLearner::new(model.layout.clone(), config, model.params.clone())
            .unwrap()
            .with_engine(engine);
        let t = time(reps, || {
            learner.step(&inner, &outer).unwrap();
        });
        out.insert(label.into(), serde_json::json!(t));
    }
    let model =
        MacawModel::<B>::init("bench", OBS, ACT, MacawConfig::default(), 0, &device).unwrap();
    let one = bufs[0].gather(&bufs[0].uniform_indices(256, &mut rng));
    // Adaptation as the browser and evaluation run it: the model is loaded once (its initial
    // thetas computed then), each adaptation uploads the batch, adapts, materialises the actor.
    let adapter = Adapter::new(model.clone());
    let t = time(reps * 4, || {
        std::hint::black_box(adapter.adapt(&one, &device).unwrap());
    });
    out.insert("adaptation".into(), serde_json::json!(t));
    let mut actor = adapter.adapt(&one, &device).unwrap();
    let obs = vec![0.1f32; OBS];
    let mut act = vec![0.0f32; ACT];
    let per_call = 1000;
    let t = time(reps * 4, || {
        for _ in 0..per_call {
            actor
                .act_into(std::hint::black_box(&obs), &mut act)
                .unwrap();
        }
    });
    out.insert(
        "act".into(),
        serde_json::json!(t.map(|v| v / per_call as f64)),
    );
    serde_json::json!({ "backend": name, "seconds_median_min_max": out })
}

fn main() {
    macaw_core::tune_allocator();
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let reps: usize = arg("--reps").map_or(15, |r| r.parse().expect("--reps N"));
    #[allow(unused_mut)]
    let mut results = vec![bench::<burn_flex::Flex>("flex", reps)];
    #[cfg(feature = "ndarray")]
    results.push(bench::<burn_ndarray::NdArray<f32>>("ndarray", reps));
    let reference = [
        ("meta_step_second_order", 0.229),
        ("meta_step_first_order", 0.127),
        ("meta_step_second_order_reference", 0.229),
        ("meta_step_first_order_reference", 0.127),
        ("adaptation", 8.6e-3),
        ("act", 245e-6),
    ];
    println!("{:<26}{:>12}{:>22}", "", "PyTorch ref", "");
    for r in &results {
        println!("backend: {}", r["backend"].as_str().unwrap());
        for (k, pt) in reference {
            let v = &r["seconds_median_min_max"][k];
            let (med, lo, hi) = (
                v[0].as_f64().unwrap(),
                v[1].as_f64().unwrap(),
                v[2].as_f64().unwrap(),
            );
            let fmt = |s: f64| {
                if s < 1e-3 {
                    format!("{:.1} us", s * 1e6)
                } else {
                    format!("{:.2} ms", s * 1e3)
                }
            };
            println!(
                "  {:<34}{:>12}  median {:>10} (min {}, max {})  {:.1}x",
                k,
                fmt(pt),
                fmt(med),
                fmt(lo),
                fmt(hi),
                pt / med
            );
        }
    }
    let pytorch: serde_json::Map<String, serde_json::Value> = reference
        .iter()
        .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
        .collect();
    let json = serde_json::json!({ "machine": "see README", "pytorch_reference_seconds": pytorch, "results": results });
    match arg("--json") {
        Some(path) => {
            std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).expect("write JSON")
        }
        None => println!("{}", serde_json::to_string(&json).unwrap()),
    }
}
